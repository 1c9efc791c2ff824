<!-- Brad shifts his gaze to Rachel's eyes for good (gazeShift changes his rest gaze). -->
<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="shiftrachel" characterId="Brad">
  <gazeShift id="s1" target="Rachel" influence="HEAD" start="0" end="1.5"/>
</bml>
