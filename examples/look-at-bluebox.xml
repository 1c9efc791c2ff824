<!-- Brad turns eyes, head and neck to the blue box for four seconds, then returns. -->
<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="lookbox" characterId="Brad">
  <gaze id="g1" target="bluebox" influence="NECK" start="0" end="4"/>
</bml>
