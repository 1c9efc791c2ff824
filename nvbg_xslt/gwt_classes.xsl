<?xml version="1.0" encoding="UTF-8"?>
<!-- The gaze classes of the paper's Table 2 (section 4.1.2) and the constants the GWT rules
     scale. Each class names the keys of its gazing controller (joint selection), its
     priority key, and the keys it leaves out ("hold"), which a second controller drives when
     a GWT biases them (section 5: one controller gazes, the other expresses). -->
<xsl:stylesheet version="1.0" xmlns:xsl="http://www.w3.org/1999/XSL/Transform"
    xmlns:exsl="http://exslt.org/common" xmlns:gwt="urn:gaze-realizer:gwt"
    exclude-result-prefixes="exsl gwt">

  <xsl:variable name="gwt-classes-rtf">
    <gwt:class name="EyeOnly" low="EYES" high="EYES" priority="" hold-low="BACK" hold-high="HEAD"/>
    <gwt:class name="EyeHead" low="NECK" high="EYES" priority="" hold-low="BACK" hold-high="CHEST"/>
    <gwt:class name="EyeHeadTorso" low="BACK" high="EYES" priority="" hold-low="" hold-high=""/>
    <!-- Head movements: the head carries the gaze (priority HEAD), the eyes stay on target. -->
    <gwt:class name="HeadOnly" low="NECK" high="EYES" priority="HEAD" hold-low="BACK" hold-high="CHEST"/>
    <gwt:class name="HeadTorso" low="BACK" high="EYES" priority="HEAD" hold-low="" hold-high=""/>
  </xsl:variable>
  <xsl:variable name="gwt-classes" select="exsl:node-set($gwt-classes-rtf)/gwt:class"/>

  <xsl:variable name="gwt-keys-rtf">
    <!-- pitch-limit: the key's default pitch limit up and down, degrees (gaze/defaults.py,
         SmartBody me_ct_gaze.cpp; a test holds the two equal). -->
    <gwt:key name="BACK" index="0" element="back" pitch-limit="15"/>
    <gwt:key name="CHEST" index="1" element="chest" pitch-limit="6"/>
    <gwt:key name="NECK" index="2" element="neck" pitch-limit="25"/>
    <gwt:key name="HEAD" index="3" element="head" pitch-limit="20"/>
    <gwt:key name="EYES" index="4" element="eyes" pitch-limit="35"/>
  </xsl:variable>
  <xsl:variable name="gwt-keys" select="exsl:node-set($gwt-keys-rtf)/gwt:key"/>

  <!-- Neutral speeds (deg/s) that the GWT speed factor scales: the head near the paper era's
       180 deg/s (smartbody-gaze.md 3.2) but slow enough that the speed, not the smoothing,
       sets the shift's duration; the eyes keep their saccadic speed (the EGM's eye model is
       procedural, the GWT changes head and torso only). -->
  <xsl:variable name="gwt-head-speed" select="120"/>
  <xsl:variable name="gwt-eye-speed" select="1000"/>
  <!-- A bowed or raised head with the eyes on target needs the eyes to counter the head's
       bias: their pitch limit is raised to the bias plus this margin when their default
       (35 deg) would not reach. -->
  <xsl:variable name="gwt-eye-margin" select="10"/>
</xsl:stylesheet>
