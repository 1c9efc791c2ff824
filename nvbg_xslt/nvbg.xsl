<?xml version="1.0" encoding="UTF-8"?>
<!-- The NVBG-style rule pipeline: an abstract request in, SmartBody-dialect BML out.
     - <act> (a vrExpress message): FML gaze reasons and BML speech (nvbg_gaze.xsl);
     - <bml>: copied, with every styled gaze expanded (gwt_rules.xsl);
     - anything else (a bare <gaze style=".."/>): wrapped in a <bml> block.
     Parameters come from bml/nvbg.py; no file or network access (XSLTAccessControl DENY_ALL),
     includes only from this directory or the extra rules directory. -->
<xsl:stylesheet version="1.0" xmlns:xsl="http://www.w3.org/1999/XSL/Transform"
    xmlns:sbm="http://ict.usc.edu">
  <xsl:include href="gwt_params.xsl"/>
  <xsl:include href="gwt_classes.xsl"/>
  <xsl:include href="gwt_rules.xsl"/>
  <xsl:include href="nvbg_gaze.xsl"/>

  <xsl:output method="xml" encoding="UTF-8" omit-xml-declaration="yes"/>

  <xsl:param name="character" select="''"/>
  <xsl:param name="block-id" select="'nvbg'"/>
  <xsl:param name="speaker" select="''"/>
  <xsl:param name="addressee" select="''"/>

  <xsl:template match="/">
    <xsl:choose>
      <xsl:when test="*[local-name() = 'act']">
        <xsl:apply-templates select="*" mode="nvbg-act"/>
      </xsl:when>
      <xsl:when test="*[local-name() = 'bml']">
        <xsl:apply-templates select="*" mode="nvbg-block"/>
      </xsl:when>
      <xsl:otherwise>
        <bml id="{$block-id}">
          <xsl:if test="$character != ''">
            <xsl:attribute name="characterId"><xsl:value-of select="$character"/></xsl:attribute>
          </xsl:if>
          <xsl:apply-templates select="*"/>
        </bml>
      </xsl:otherwise>
    </xsl:choose>
  </xsl:template>

  <xsl:template match="*" mode="nvbg-block">
    <xsl:copy>
      <xsl:copy-of select="namespace::*"/>
      <xsl:if test="not(@id)">
        <xsl:attribute name="id"><xsl:value-of select="$block-id"/></xsl:attribute>
      </xsl:if>
      <xsl:if test="not(@characterId) and $character != ''">
        <xsl:attribute name="characterId"><xsl:value-of select="$character"/></xsl:attribute>
      </xsl:if>
      <xsl:apply-templates select="@*|node()"/>
    </xsl:copy>
  </xsl:template>

  <xsl:template match="@*|node()">
    <xsl:copy>
      <xsl:apply-templates select="@*|node()"/>
    </xsl:copy>
  </xsl:template>
</xsl:stylesheet>
