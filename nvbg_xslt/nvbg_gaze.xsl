<?xml version="1.0" encoding="UTF-8"?>
<!-- NVBG's own input: <act> with <fml> gaze reasons and <bml> speech (a vrExpress message).
     Gaze reasons map onto NVBG's focus and aversion templates (NVBG_transform.xsl and
     NVBG_behavior_description.xsl; the table in smartbody-gaze.md section 7); speech and the
     rest of the <bml> pass through, marks included. -->
<xsl:stylesheet version="1.0" xmlns:xsl="http://www.w3.org/1999/XSL/Transform"
    xmlns:exsl="http://exslt.org/common" xmlns:gwt="urn:gaze-realizer:gwt"
    xmlns:sbm="http://ict.usc.edu"
    exclude-result-prefixes="exsl gwt">

  <xsl:variable name="nvbg-reasons-rtf">
    <gwt:reason name="planning_speech_look_at_hearer" template="focus"/>
    <gwt:reason name="speaking" template="focus"/>
    <gwt:reason name="speech_done" template="focus"/>
    <gwt:reason name="planning_speech_hold_turn" template="avert" track="eyes-offset"/>
    <gwt:reason name="planning_speech_rejection_goal_satisfied" template="avert" track="eyes-offset"/>
    <gwt:reason name="speech_done_hold_turn" template="avert" track="eyes-offset"/>
    <gwt:reason name="planning" template="avert" track="eyes-offset"/>
    <gwt:reason name="planning_speech_rejection" template="avert" track="sideways-down"/>
    <gwt:reason name="planning_speech_acceptance_reluctant" template="avert" track="sideways-down"/>
    <gwt:reason name="planning_speech_remembering" template="avert" track="sideways-up"/>
  </xsl:variable>
  <xsl:variable name="nvbg-reasons" select="exsl:node-set($nvbg-reasons-rtf)/gwt:reason"/>

  <xsl:variable name="nvbg-tracks-rtf">
    <gwt:track name="eyes-offset" direction="POLAR 260" angle="20"/>
    <gwt:track name="eyes" direction="POLAR 100" angle="20"/>
    <gwt:track name="down" direction="POLAR 180" angle="20"/>
    <gwt:track name="sideways-down" direction="POLAR 135" angle="20"/>
    <gwt:track name="up" direction="POLAR 0" angle="20"/>
    <gwt:track name="sideways-up" direction="POLAR 45" angle="20"/>
    <gwt:track name="other" direction="POLAR 100" angle="10"/>
  </xsl:variable>
  <xsl:variable name="nvbg-tracks" select="exsl:node-set($nvbg-tracks-rtf)/gwt:track"/>

  <xsl:template match="*" mode="nvbg-act">
    <xsl:variable name="bml" select="*[local-name() = 'bml']"/>
    <bml id="{$block-id}">
      <xsl:if test="$character != ''">
        <xsl:attribute name="characterId"><xsl:value-of select="$character"/></xsl:attribute>
      </xsl:if>
      <xsl:apply-templates select="$bml/node()"/>
      <xsl:apply-templates select="*[local-name() = 'fml']/*[local-name() = 'gaze']"
          mode="nvbg-reason"/>
    </bml>
  </xsl:template>

  <!-- FML <gaze target="X">reason</gaze> (or type="reason"; no reason: look at the target).
       A reason given both ways must agree: which one was meant cannot be told. -->
  <xsl:template match="*" mode="nvbg-reason">
    <xsl:variable name="type-reason" select="normalize-space(@type)"/>
    <xsl:variable name="text-reason" select="normalize-space(.)"/>
    <xsl:if test="$type-reason != '' and $text-reason != '' and $type-reason != $text-reason">
      <xsl:call-template name="gwt-fail">
        <xsl:with-param name="message" select="concat('FML gaze reason given twice, as type=&quot;',
            $type-reason, '&quot; and as text &quot;', $text-reason, '&quot;; give one')"/>
      </xsl:call-template>
    </xsl:if>
    <xsl:variable name="reason">
      <xsl:choose>
        <xsl:when test="$type-reason != ''"><xsl:value-of select="$type-reason"/></xsl:when>
        <xsl:otherwise><xsl:value-of select="$text-reason"/></xsl:otherwise>
      </xsl:choose>
    </xsl:variable>
    <xsl:variable name="rule" select="$nvbg-reasons[@name = $reason]"/>
    <xsl:variable name="target">
      <xsl:call-template name="nvbg-participant">
        <xsl:with-param name="name" select="string(@target)"/>
      </xsl:call-template>
    </xsl:variable>
    <xsl:variable name="n" select="count(preceding-sibling::*[local-name() = 'gaze']) + 1"/>
    <xsl:choose>
      <xsl:when test="@style">
        <!-- prev_target goes along: the GWT rules point the left-out keys at it -->
        <xsl:variable name="request-rtf">
          <gaze id="fml_g{$n}" target="{$target}" style="{@style}">
            <xsl:if test="@prev_target">
              <xsl:attribute name="prev_target">
                <xsl:call-template name="nvbg-participant">
                  <xsl:with-param name="name" select="string(@prev_target)"/>
                </xsl:call-template>
              </xsl:attribute>
            </xsl:if>
          </gaze>
        </xsl:variable>
        <xsl:apply-templates select="exsl:node-set($request-rtf)/*"/>
      </xsl:when>
      <xsl:when test="$reason = '' or $rule/@template = 'focus'">
        <gaze id="focus_g{$n}" target="{$target}" direction="POLAR 0" angle="0"/>
      </xsl:when>
      <xsl:when test="$rule/@template = 'avert'">
        <xsl:variable name="track" select="$nvbg-tracks[@name = $rule/@track]"/>
        <gaze id="avert_g{$n}" sbm:joint-range="NECK HEAD EYES" target="{$target}"
            direction="{$track/@direction}" angle="{$track/@angle}"/>
      </xsl:when>
      <xsl:otherwise>
        <xsl:call-template name="gwt-fail">
          <xsl:with-param name="message">
            <xsl:value-of select="concat('unknown FML gaze reason &quot;', $reason,
                '&quot;; expected one of ')"/>
            <xsl:for-each select="$nvbg-reasons">
              <xsl:value-of select="@name"/>
              <xsl:if test="position() != last()">, </xsl:if>
            </xsl:for-each>
            <xsl:text> (or none: look at the target)</xsl:text>
          </xsl:with-param>
        </xsl:call-template>
      </xsl:otherwise>
    </xsl:choose>
  </xsl:template>

  <!-- An FML participant name: addressee (or none, or hearer) and speaker are the message's;
       other names pass through. -->
  <xsl:template name="nvbg-participant">
    <xsl:param name="name"/>
    <xsl:choose>
      <xsl:when test="$name = '' or $name = 'addressee' or $name = 'hearer'">
        <xsl:value-of select="$addressee"/>
      </xsl:when>
      <xsl:when test="$name = 'speaker'"><xsl:value-of select="$speaker"/></xsl:when>
      <xsl:otherwise><xsl:value-of select="$name"/></xsl:otherwise>
    </xsl:choose>
  </xsl:template>
</xsl:stylesheet>
