<?xml version="1.0" encoding="UTF-8"?>
<!-- GWT gaze styles (paper 4.2.4): <gaze style="GWT_<Class>[_head_<b>][_torso_<b>][_velocity_<b>]"
     target="X"/> becomes SmartBody-dialect gazes. Joint selection and priority come from the
     class (gwt_classes.xsl), the vertical bias and the speed from the distilled GWT table
     (gwt_params.xsl): one row per component, biases summed (the rows change disjoint keys),
     speed factors multiplied. Where the class leaves out keys that the GWT biases, a second
     gaze on those keys only (mutually exclusive with the first) expresses the bias while the
     first one gazes (paper section 5); it looks at prev_target when the request names one,
     so the left-out keys stay where they were. -->
<xsl:stylesheet version="1.0" xmlns:xsl="http://www.w3.org/1999/XSL/Transform"
    xmlns:exsl="http://exslt.org/common" xmlns:str="http://exslt.org/strings"
    xmlns:gwt="urn:gaze-realizer:gwt" xmlns:sbm="http://ict.usc.edu"
    exclude-result-prefixes="exsl str gwt">

  <xsl:variable name="sbm-ns" select="'http://ict.usc.edu'"/>

  <xsl:template name="gwt-fail">
    <xsl:param name="message"/>
    <xsl:message terminate="yes">
      <xsl:value-of select="concat('NVBG: ', $message)"/>
    </xsl:message>
  </xsl:template>

  <!-- Fail with `message` followed by the style grammar (what exists). -->
  <xsl:template name="gwt-fail-style">
    <xsl:param name="message"/>
    <xsl:call-template name="gwt-fail">
      <xsl:with-param name="message">
        <xsl:value-of select="concat($message, '; ')"/>
        <xsl:call-template name="gwt-grammar"/>
      </xsl:with-param>
    </xsl:call-template>
  </xsl:template>

  <xsl:template name="gwt-grammar">
    <xsl:text>styles are GWT_&lt;Class&gt; followed by any of</xsl:text>
    <xsl:for-each select="$gwt-params[not(@component = preceding-sibling::gwt:row/@component)]">
      <xsl:variable name="component" select="@component"/>
      <xsl:value-of select="concat(' _', $component, '_&lt;')"/>
      <xsl:for-each select="$gwt-params[@component = $component]">
        <xsl:value-of select="@behaviour"/>
        <xsl:if test="position() != last()">|</xsl:if>
      </xsl:for-each>
      <xsl:text>&gt;</xsl:text>
    </xsl:for-each>
    <xsl:text> in any order, with Class one of </xsl:text>
    <xsl:for-each select="$gwt-classes">
      <xsl:value-of select="@name"/>
      <xsl:if test="position() != last()">, </xsl:if>
    </xsl:for-each>
  </xsl:template>

  <!-- A style no rule knows (extra rule directories may add templates for their own). -->
  <xsl:template match="*[local-name() = 'gaze'][@style]" priority="-0.4">
    <xsl:call-template name="gwt-fail-style">
      <xsl:with-param name="message" select="concat('unknown gaze style &quot;', @style, '&quot;')"/>
    </xsl:call-template>
  </xsl:template>

  <xsl:template match="*[local-name() = 'gaze'][starts-with(@style, 'GWT_')]">
    <xsl:variable name="style" select="string(@style)"/>
    <xsl:variable name="tokens" select="str:tokenize(substring-after($style, 'GWT_'), '_')"/>
    <xsl:variable name="class" select="$gwt-classes[@name = string($tokens[1])]"/>
    <xsl:call-template name="gwt-check-style">
      <xsl:with-param name="style" select="$style"/>
      <xsl:with-param name="tokens" select="$tokens"/>
      <xsl:with-param name="class" select="$class"/>
    </xsl:call-template>
    <xsl:variable name="chosen-rtf">
      <xsl:for-each select="$gwt-params">
        <xsl:variable name="component" select="string(@component)"/>
        <xsl:variable name="given" select="$tokens[position() mod 2 = 0][. = $component]"/>
        <xsl:if test="($given and string($given/following-sibling::*[1]) = @behaviour)
                      or (not($given) and @behaviour = 'neutral')">
          <xsl:copy-of select="."/>
        </xsl:if>
      </xsl:for-each>
    </xsl:variable>
    <xsl:variable name="rows" select="exsl:node-set($chosen-rtf)/*"/>
    <xsl:variable name="speed">
      <xsl:call-template name="gwt-product">
        <xsl:with-param name="values" select="$rows/@speed"/>
      </xsl:call-template>
    </xsl:variable>
    <xsl:variable name="head" select="sum($rows/@HEAD)"/>
    <xsl:variable name="chest" select="sum($rows/@CHEST)"/>
    <xsl:variable name="back" select="sum($rows/@BACK)"/>
    <xsl:variable name="speeds"
        select="concat(format-number($gwt-head-speed * $speed, '0.##'), ' ', $gwt-eye-speed)"/>
    <xsl:variable name="id">
      <xsl:choose>
        <xsl:when test="@id"><xsl:value-of select="@id"/></xsl:when>
        <xsl:otherwise><xsl:value-of select="concat('gwt_', generate-id())"/></xsl:otherwise>
      </xsl:choose>
    </xsl:variable>

    <xsl:element name="gaze" namespace="{namespace-uri()}">
      <xsl:call-template name="gwt-copy-attributes"/>
      <xsl:attribute name="id"><xsl:value-of select="$id"/></xsl:attribute>
      <xsl:attribute name="sbm:joint-range">
        <xsl:value-of select="concat($class/@low, ' ', $class/@high)"/>
      </xsl:attribute>
      <xsl:attribute name="sbm:joint-speed"><xsl:value-of select="$speeds"/></xsl:attribute>
      <xsl:if test="$class/@priority != ''">
        <xsl:attribute name="sbm:priority-joint">
          <xsl:value-of select="$class/@priority"/>
        </xsl:attribute>
      </xsl:if>
      <xsl:call-template name="gwt-key-settings">
        <xsl:with-param name="low" select="$class/@low"/>
        <xsl:with-param name="high" select="$class/@high"/>
        <xsl:with-param name="head" select="$head"/>
        <xsl:with-param name="chest" select="$chest"/>
        <xsl:with-param name="back" select="$back"/>
      </xsl:call-template>
      <xsl:apply-templates select="node()"/>
    </xsl:element>

    <xsl:if test="$class/@hold-low != ''">
      <xsl:variable name="lo" select="$gwt-keys[@name = $class/@hold-low]/@index"/>
      <xsl:variable name="hi" select="$gwt-keys[@name = $class/@hold-high]/@index"/>
      <xsl:if test="($head != 0 and 3 &gt;= $lo and 3 &lt;= $hi)
                    or ($chest != 0 and 1 &gt;= $lo and 1 &lt;= $hi)
                    or ($back != 0 and 0 &gt;= $lo and 0 &lt;= $hi)">
        <xsl:element name="gaze" namespace="{namespace-uri()}">
          <xsl:call-template name="gwt-copy-attributes"/>
          <xsl:attribute name="id"><xsl:value-of select="concat($id, '_express')"/></xsl:attribute>
          <xsl:if test="@prev_target">
            <xsl:attribute name="target"><xsl:value-of select="@prev_target"/></xsl:attribute>
          </xsl:if>
          <xsl:if test="@sbm:handle">
            <xsl:attribute name="sbm:handle">
              <xsl:value-of select="concat(@sbm:handle, '_express')"/>
            </xsl:attribute>
          </xsl:if>
          <xsl:attribute name="sbm:joint-range">
            <xsl:value-of select="concat($class/@hold-low, ' ', $class/@hold-high)"/>
          </xsl:attribute>
          <xsl:attribute name="sbm:joint-speed"><xsl:value-of select="$speeds"/></xsl:attribute>
          <xsl:call-template name="gwt-key-settings">
            <xsl:with-param name="low" select="$class/@hold-low"/>
            <xsl:with-param name="high" select="$class/@hold-high"/>
            <xsl:with-param name="head" select="$head"/>
            <xsl:with-param name="chest" select="$chest"/>
            <xsl:with-param name="back" select="$back"/>
          </xsl:call-template>
        </xsl:element>
      </xsl:if>
    </xsl:if>
  </xsl:template>

  <xsl:template name="gwt-check-style">
    <xsl:param name="style"/>
    <xsl:param name="tokens"/>
    <xsl:param name="class"/>
    <!-- str:tokenize drops empty tokens, so "GWT_EyeHead__head__bowed" or a trailing "_"
         would otherwise pass as a well-formed style -->
    <xsl:if test="contains(concat($style, '_'), '__')">
      <xsl:call-template name="gwt-fail-style">
        <xsl:with-param name="message" select="concat('style &quot;', $style,
            '&quot; has an empty part (two underscores in a row, or one at the end)')"/>
      </xsl:call-template>
    </xsl:if>
    <xsl:if test="not($class)">
      <xsl:call-template name="gwt-fail-style">
        <xsl:with-param name="message" select="concat('unknown gaze class &quot;',
            string($tokens[1]), '&quot; in style &quot;', $style, '&quot;')"/>
      </xsl:call-template>
    </xsl:if>
    <xsl:if test="count($tokens) mod 2 = 0">
      <xsl:call-template name="gwt-fail-style">
        <xsl:with-param name="message" select="concat('style &quot;', $style,
            '&quot; has a component without a behaviour')"/>
      </xsl:call-template>
    </xsl:if>
    <xsl:for-each select="$tokens[position() mod 2 = 0]">
      <xsl:variable name="component" select="string(.)"/>
      <xsl:variable name="behaviour" select="string(following-sibling::*[1])"/>
      <xsl:if test="not($gwt-params[@component = $component and @behaviour = $behaviour])">
        <xsl:call-template name="gwt-fail-style">
          <xsl:with-param name="message" select="concat('unknown style part &quot;_',
              $component, '_', $behaviour, '&quot; in &quot;', $style, '&quot;')"/>
        </xsl:call-template>
      </xsl:if>
      <xsl:if test="preceding-sibling::*[position() mod 2 = 0][. = $component]">
        <xsl:call-template name="gwt-fail-style">
          <xsl:with-param name="message" select="concat('style &quot;', $style,
              '&quot; names ', $component, ' twice')"/>
        </xsl:call-template>
      </xsl:if>
    </xsl:for-each>
    <!-- the parser lets a time hint override sbm:joint-speed, which would silently drop the
         style's velocity -->
    <xsl:if test="@sbm:time-hint">
      <xsl:call-template name="gwt-fail">
        <xsl:with-param name="message" select="concat('the gaze with style &quot;', $style,
            '&quot; cannot take sbm:time-hint: the style sets the speed (sbm:joint-speed)')"/>
      </xsl:call-template>
    </xsl:if>
    <!-- a blank target is no target to the parser: it would drop both gazes with a warning -->
    <xsl:if test="normalize-space(@target) = ''">
      <xsl:call-template name="gwt-fail">
        <xsl:with-param name="message" select="concat('the gaze with style &quot;', $style,
            '&quot; needs a target, target=&quot;name&quot; or &quot;name:joint&quot;')"/>
      </xsl:call-template>
    </xsl:if>
  </xsl:template>

  <!-- Every attribute of the request except the ones the rules decide. -->
  <xsl:template name="gwt-copy-attributes">
    <xsl:copy-of select="@*[not(local-name() = 'style' or local-name() = 'prev_target'
        or (namespace-uri() = $sbm-ns and (local-name() = 'joint-range'
            or local-name() = 'joint-speed' or local-name() = 'priority-joint')))]"/>
  </xsl:template>

  <!-- Per-key children <sbm:head pitch="45" pitch-min="45"/> for the biased keys in
       [low, high]. A key's pitch limit bounds its own, parent-relative rotation: with the
       keys below it biased by B (signed, positive down) and its own bias b, looking at the
       target takes about b - B. So the limit on b's side opens to |b| (as in the paper's
       example), or to |b - B| where that is on the same side and more (a raised head over a
       bowed torso); where b - B is on the other side (a head bowed less than the torso under
       it) that side opens to |b - B|. A limit is written only where it opens beyond the key's
       default, never to narrow it. When the range holds the eyes and the head is biased
       beyond what the eyes can counter, the eyes' limit opens so they stay on target. -->
  <xsl:template name="gwt-key-settings">
    <xsl:param name="low"/>
    <xsl:param name="high"/>
    <xsl:param name="head"/>
    <xsl:param name="chest"/>
    <xsl:param name="back"/>
    <xsl:variable name="lo" select="$gwt-keys[@name = $low]/@index"/>
    <xsl:variable name="hi" select="$gwt-keys[@name = $high]/@index"/>
    <xsl:for-each select="$gwt-keys[@index &gt;= $lo and @index &lt;= $hi]">
      <xsl:variable name="bias">
        <xsl:choose>
          <xsl:when test="@name = 'HEAD'"><xsl:value-of select="$head"/></xsl:when>
          <xsl:when test="@name = 'CHEST'"><xsl:value-of select="$chest"/></xsl:when>
          <xsl:when test="@name = 'BACK'"><xsl:value-of select="$back"/></xsl:when>
          <xsl:otherwise>0</xsl:otherwise>
        </xsl:choose>
      </xsl:variable>
      <xsl:if test="$bias != 0">
        <xsl:variable name="below">
          <xsl:choose>
            <xsl:when test="@name = 'HEAD'"><xsl:value-of select="$chest + $back"/></xsl:when>
            <xsl:when test="@name = 'CHEST'"><xsl:value-of select="$back"/></xsl:when>
            <xsl:otherwise>0</xsl:otherwise>
          </xsl:choose>
        </xsl:variable>
        <xsl:variable name="needed" select="$bias - $below"/>
        <xsl:variable name="same-side" select="($needed &gt; 0) = ($bias &gt; 0)"/>
        <xsl:variable name="own">
          <xsl:call-template name="gwt-max">
            <xsl:with-param name="a" select="$bias * (1 - 2 * ($bias &lt; 0))"/>
            <xsl:with-param name="b" select="$needed * (1 - 2 * ($needed &lt; 0)) * $same-side"/>
          </xsl:call-template>
        </xsl:variable>
        <xsl:variable name="other" select="$needed * (1 - 2 * ($needed &lt; 0)) * not($same-side)"/>
        <!-- pitch-min is the down limit: the side of a positive bias -->
        <xsl:variable name="own-side" select="substring('minmax', 1 + 3 * ($bias &lt; 0), 3)"/>
        <xsl:variable name="other-side" select="substring('maxmin', 1 + 3 * ($bias &lt; 0), 3)"/>
        <xsl:element name="sbm:{@element}">
          <xsl:attribute name="pitch">
            <xsl:value-of select="format-number($bias, '0.##')"/>
          </xsl:attribute>
          <xsl:if test="round($own * 100) div 100 &gt; @pitch-limit">
            <xsl:attribute name="{concat('pitch-', $own-side)}">
              <xsl:value-of select="format-number($own, '0.##')"/>
            </xsl:attribute>
          </xsl:if>
          <xsl:if test="round($other * 100) div 100 &gt; @pitch-limit">
            <xsl:attribute name="{concat('pitch-', $other-side)}">
              <xsl:value-of select="format-number($other, '0.##')"/>
            </xsl:attribute>
          </xsl:if>
        </xsl:element>
      </xsl:if>
      <xsl:variable name="eyes-need" select="$head * (1 - 2 * ($head &lt; 0)) + $gwt-eye-margin"/>
      <xsl:if test="@name = 'EYES' and $eyes-need &gt; @pitch-limit">
        <!-- a bowed head (positive pitch) has the eyes looking up: open the up-limit -->
        <xsl:element name="sbm:eyes">
          <xsl:attribute name="{concat('pitch-', substring('maxmin', 1 + 3 * ($head &lt; 0), 3))}">
            <xsl:value-of select="format-number($eyes-need, '0.##')"/>
          </xsl:attribute>
        </xsl:element>
      </xsl:if>
    </xsl:for-each>
  </xsl:template>

  <xsl:template name="gwt-max">
    <xsl:param name="a"/>
    <xsl:param name="b"/>
    <xsl:choose>
      <xsl:when test="$a &gt;= $b"><xsl:value-of select="$a"/></xsl:when>
      <xsl:otherwise><xsl:value-of select="$b"/></xsl:otherwise>
    </xsl:choose>
  </xsl:template>

  <xsl:template name="gwt-product">
    <xsl:param name="values"/>
    <xsl:param name="acc" select="1"/>
    <xsl:choose>
      <xsl:when test="not($values)"><xsl:value-of select="$acc"/></xsl:when>
      <xsl:otherwise>
        <xsl:call-template name="gwt-product">
          <xsl:with-param name="values" select="$values[position() &gt; 1]"/>
          <xsl:with-param name="acc" select="$acc * $values[1]"/>
        </xsl:call-template>
      </xsl:otherwise>
    </xsl:choose>
  </xsl:template>
</xsl:stylesheet>
