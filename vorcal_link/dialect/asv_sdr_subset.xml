<?xml version="1.0"?>
<!--
  A wire-compatible subset of the asv-soft SDR payload dialect: only what vorcal reads.

  Source: asv_sdr.xml in https://github.com/asv-soft/asv-mavlink (MIT License,
  copyright (c) 2023 Asv Soft LLC), commit 1d35bb10e004fb64b28f5fbef43f9d9454b31ca7.
  Kept: the MAV_TYPE entry of the payload's heartbeat, the ASV_SDR_CUSTOM_MODE values the
  heartbeat's custom_mode carries, and ASV_SDR_RECORD_DATA_VOR with every field, in the
  published order, types and names (they fix the wire layout and CRC_EXTRA). Descriptions
  are the published ones. tests/test_asv_sdr.py checks this against mavgen's output for the
  published file. See docs/DIALECT.md.

  asv-soft ids: messages and commands 13100 - 13199, heartbeat MAV_TYPE 251.
-->
<mavlink>
  <include>common.xml</include>
  <enums>
    <enum name="MAV_TYPE">
      <entry value="251" name="MAV_TYPE_ASV_SDR_PAYLOAD">
        <description>Used to identify Software-defined radio payload in HEARTBEAT packet.</description>
      </entry>
    </enum>
    <enum name="ASV_SDR_CUSTOM_MODE">
      <description>A mapping of SDR payload modes for custom_mode field of heartbeat. Value of enum must be equal to message id from ASV_SDR_RECORD_DATA_* 13150-13199</description>
      <entry value="0" name="ASV_SDR_CUSTOM_MODE_IDLE">
        <description>Default mode. Do nothing.</description>
      </entry>
      <entry value="13135" name="ASV_SDR_CUSTOM_MODE_LLZ">
        <description>Localizer measure mode. In this mode should send and record ASV_SDR_RECORD_DATA_LLZ</description>
      </entry>
      <entry value="13136" name="ASV_SDR_CUSTOM_MODE_GP">
        <description>Glide Path measure mode. In this mode should send and record ASV_SDR_RECORD_DATA_GP</description>
      </entry>
      <entry value="13137" name="ASV_SDR_CUSTOM_MODE_VOR">
        <description>VOR measure mode. In this mode should send and record ASV_SDR_RECORD_DATA_VOR</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="13137" name="ASV_SDR_RECORD_DATA_VOR">
      <description>VOR reciever record data.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint32_t" name="data_index">Data index in record</field>
      <field type="uint8_t[16]" name="record_guid">Record GUID.</field>
      <field type="uint64_t" name="time_unix_usec" units="us">Timestamp (UNIX epoch time).</field>
      <!-- The global position, as returned by the GNSS receiver -->
      <field type="uint8_t" name="gnss_fix_type" enum="GPS_FIX_TYPE">GPS fix type.</field>
      <field type="int32_t" name="gnss_lat" units="degE7">Latitude (WGS84, EGM96 ellipsoid)</field>
      <field type="int32_t" name="gnss_lon" units="degE7">Longitude (WGS84, EGM96 ellipsoid)</field>
      <field type="int32_t" name="gnss_alt" units="mm">Altitude (MSL). Positive for up. Note that virtually all GPS modules provide the MSL altitude in addition to the WGS84 altitude.</field>
      <field type="uint16_t" name="gnss_eph">GPS HDOP horizontal dilution of position (unitless). If unknown, set to: UINT16_MAX</field>
      <field type="uint16_t" name="gnss_epv">GPS VDOP vertical dilution of position (unitless). If unknown, set to: UINT16_MAX</field>
      <field type="uint16_t" name="gnss_vel" units="cm/s">GPS ground speed. If unknown, set to: UINT16_MAX</field>
      <field type="uint8_t" name="gnss_satellites_visible">Number of satellites visible. If unknown, set to 255</field>
      <field type="int32_t" name="gnss_alt_ellipsoid" units="mm">Altitude (above WGS84, EGM96 ellipsoid). Positive for up.</field>
      <field type="uint32_t" name="gnss_h_acc" units="mm">Position uncertainty. Positive for up.</field>
      <field type="uint32_t" name="gnss_v_acc" units="mm">Altitude uncertainty. Positive for up.</field>
      <field type="uint32_t" name="gnss_vel_acc" units="mm">Speed uncertainty. Positive for up.</field>
      <!-- The filtered global position (e.g. fused GNSS and accelerometers). The position is in GPS-frame (right-handed, Z-up) -->
      <field type="int32_t" name="lat" units="degE7">Filtered global position latitude, expressed</field>
      <field type="int32_t" name="lon" units="degE7">Filtered global position longitude, expressed</field>
      <field type="int32_t" name="alt" units="mm">Filtered global position altitude (MSL).</field>
      <field type="int32_t" name="relative_alt" units="mm">Altitude above ground</field>
      <field type="int16_t" name="vx" units="cm/s">Ground X Speed (Latitude, positive north)</field>
      <field type="int16_t" name="vy" units="cm/s">Ground Y Speed (Longitude, positive east)</field>
      <field type="int16_t" name="vz" units="cm/s">Ground Z Speed (Altitude, positive down)</field>
      <field type="uint16_t" name="hdg" units="cdeg">Vehicle heading (yaw angle), 0.0..359.99 degrees. If unknown, set to: UINT16_MAX</field>
      <!-- ATTITUDE data -->
      <field type="float" name="roll" units="rad">Roll angle (-pi..+pi)</field>
      <field type="float" name="pitch" units="rad">Pitch angle (-pi..+pi)</field>
      <field type="float" name="yaw" units="rad">Yaw angle (-pi..+pi)</field>
      <!-- Total measure data -->
      <field type="uint64_t" name="total_freq" units="Hz">Measured frequency.</field>
      <field type="int16_t" name="carrier_offset" units="Hz">Total carrier frequency offset.</field>
      <field type="float" name="azimuth" units="deg">Measured azimuth.</field>
      <field type="float" name="power" units="dBm">Total input power.</field>
      <field type="float" name="field_strength" units="uV/m">Total field strength.</field>
      
      <field type="float" name="am_30" units="%">Total aplitude modulation of 30 Hz.</field>
      <field type="int16_t" name="freq_30" units="Hz">Total frequency offset of signal 30 Hz.</field>
      
      <field type="float" name="am_9960" units="%">Total aplitude modulation of 9960 Hz.</field>
      <field type="int16_t" name="freq_9960" units="Hz">Total frequency offset of signal 9960 Hz.</field>

      <field type="float" name="deviation" units="">Deviation.</field>
      
      <field type="float" name="code_id_am_1020" units="%">Total aplitude modulation of 90Hz.</field>
      <field type="int16_t" name="code_id_freq_1020" units="Hz">Total frequency offset of signal 90 Hz.</field>
      <field type="char[4]" name="code_id" units="Letters">Code identification</field>

      <field type="int16_t" name="measure_time" units="ms">Measure time.</field>
    </message>
  </messages>
</mavlink>
