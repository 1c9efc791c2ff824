<!-- Speech starts once the gaze has reached the box; the gaze lasts until the speech ends. -->
<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="lookspeak" characterId="Brad">
  <gaze id="g1" target="bluebox" influence="NECK" start="0" ready="0.6" end="speech1:end"/>
  <speech id="speech1" start="g1:ready"><text>Have a look at <sync id="box"/>that box.</text></speech>
</bml>
