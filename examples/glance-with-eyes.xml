<!-- A quick glance at the box with the eyes only, one second. -->
<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="glance" characterId="Brad">
  <gaze id="g1" target="bluebox" influence="EYES" start="0" end="1"/>
</bml>
