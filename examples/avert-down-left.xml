<!-- Gaze aversion: look at Rachel, but 15 degrees down and to the left of her eyes. -->
<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="avert" characterId="Brad">
  <gaze id="g1" target="Rachel" influence="HEAD" offsetDirection="DOWNLEFT" offsetAngle="15"
        start="0" end="3"/>
</bml>
