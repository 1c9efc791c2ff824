<!-- Brad looks at Rachel and nods twice while the eyes stay on her (VOR). -->
<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="nodlook" characterId="Brad">
  <gaze id="g1" target="Rachel" influence="NECK" start="0" end="4"/>
  <head id="n1" lexeme="NOD" repetition="2" start="g1:ready" end="g1:ready+1.5"/>
</bml>
