<?xml version="1.0"?>
<!--
  vorcal MAVLink 2 dialect: the sensor messages of a VOR calibration aircraft
  (laser range-finder, laser line-of-sight resolvers, VOR receiver) and the
  outputs of the vorcal gateway (filter status, calibration profile).

  Message ids: private range 53000 - 53099 (see docs/DIALECT.md).
    53000 - 53009  aircraft sensor messages
    53010 - 53019  gateway outputs
  Ids are above 255, so this dialect works with MAVLink 2 only.
  asv_sdr_subset.xml adds the asv-soft SDR payload's VOR record (13137), which we read.
-->
<mavlink>
  <include>common.xml</include>
  <include>asv_sdr_subset.xml</include>
  <enums>
    <enum name="VORCAL_LASER_FLAGS" bitmask="true">
      <description>Status bits of a laser range reading.</description>
      <entry value="1" name="VORCAL_LASER_FLAGS_VALID">
        <description>The range is a valid return from the target.</description>
      </entry>
      <entry value="2" name="VORCAL_LASER_FLAGS_MULTIPLE_RETURNS">
        <description>More than one return was seen; range_m is the strongest.</description>
      </entry>
      <entry value="4" name="VORCAL_LASER_FLAGS_LOW_SIGNAL">
        <description>Return strength is below the unit's specified minimum.</description>
      </entry>
      <entry value="128" name="VORCAL_LASER_FLAGS_SIMULATED">
        <description>Produced by a simulator, not a real sensor.</description>
      </entry>
    </enum>
    <enum name="VORCAL_LOS_FLAGS" bitmask="true">
      <description>Status bits of a laser line-of-sight angle reading.</description>
      <entry value="1" name="VORCAL_LOS_FLAGS_VALID">
        <description>Both resolver angles are valid.</description>
      </entry>
      <entry value="2" name="VORCAL_LOS_FLAGS_TRACKING">
        <description>The laser is locked on the target's reflector.</description>
      </entry>
      <entry value="128" name="VORCAL_LOS_FLAGS_SIMULATED">
        <description>Produced by a simulator, not a real sensor.</description>
      </entry>
    </enum>
    <enum name="VORCAL_VOR_FLAGS" bitmask="true">
      <description>Status bits of a VOR receiver reading.</description>
      <entry value="1" name="VORCAL_VOR_FLAGS_VALID">
        <description>The radial is valid.</description>
      </entry>
      <entry value="2" name="VORCAL_VOR_FLAGS_FLAG_WARN">
        <description>The receiver shows its navigation warning flag.</description>
      </entry>
      <entry value="4" name="VORCAL_VOR_FLAGS_IDENT_OK">
        <description>The Morse ident was decoded and is in the ident field.</description>
      </entry>
      <entry value="128" name="VORCAL_VOR_FLAGS_SIMULATED">
        <description>Produced by a simulator, not a real receiver.</description>
      </entry>
    </enum>
    <enum name="VORCAL_FILTER_FLAGS" bitmask="true">
      <description>Status bits of a navigation filter in the gateway.</description>
      <entry value="1" name="VORCAL_FILTER_FLAGS_DIVERGED">
        <description>The filter failed its consistency checks and its estimate must not be used.</description>
      </entry>
      <entry value="2" name="VORCAL_FILTER_FLAGS_CONVERGED">
        <description>The calibration sigma is below the configured threshold.</description>
      </entry>
      <entry value="4" name="VORCAL_FILTER_FLAGS_NEES_HIGH">
        <description>The normalised estimation error squared is above its chi-square bound.</description>
      </entry>
      <entry value="8" name="VORCAL_FILTER_FLAGS_SMOOTHED">
        <description>Values come from the smoother, not the forward filter.</description>
      </entry>
      <entry value="128" name="VORCAL_FILTER_FLAGS_SIMULATED">
        <description>The input data came from a simulator.</description>
      </entry>
    </enum>
    <enum name="VORCAL_PROFILE_VALIDITY">
      <description>Whether a profile point may be trusted (the report leaves bins that are neither OK nor PROVISIONAL out of the harmonic fit and the tolerance verdict, and flags provisional ones).</description>
      <entry value="0" name="VORCAL_PROFILE_VALIDITY_OK">
        <description>Confirmed position fix, consistent innovations, laser shots arriving.</description>
      </entry>
      <entry value="1" name="VORCAL_PROFILE_VALIDITY_REACQUIRING">
        <description>No confirmed position fix yet (start, or after a gap or repeated gating); not binned.</description>
      </entry>
      <entry value="2" name="VORCAL_PROFILE_VALIDITY_INCONSISTENT">
        <description>The filter's windowed normalised innovations lie outside their chi-square bounds.</description>
      </entry>
      <entry value="3" name="VORCAL_PROFILE_VALIDITY_BRIDGED">
        <description>No laser shot for longer than an outage: the INS carries the filter across.</description>
      </entry>
      <entry value="4" name="VORCAL_PROFILE_VALIDITY_PROVISIONAL">
        <description>A GNSS-aided filter's point while GNSS is fused and not yet vetted: a spoof detected within the rollback window replaces it with the laser-only filter's; it counts as OK once the window passes with GNSS consistent.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="53000" name="VORCAL_LASER_RANGE">
      <description>Slant range from the aircraft laser range-finder to the VOR station or a surveyed target.</description>
      <field type="uint64_t" name="time_usec" units="us">Aircraft time since boot at the measurement.</field>
      <field type="float" name="range_m" units="m">Slant range from the laser to the target's reflector.</field>
      <field type="float" name="strength">Return strength, dimensionless, 0 (none) to 1 (saturated).</field>
      <field type="uint8_t" name="flags" enum="VORCAL_LASER_FLAGS" display="bitmask">Reading status bits (dimensionless).</field>
      <extensions/>
      <field type="uint8_t" name="target_id">Target the laser is on: 0 the VOR station, 1.. the scenario's surveyed targets in order; senders without it mean the station (dimensionless).</field>
    </message>
    <message id="53001" name="VORCAL_LOS_ANGLES">
      <description>Laser line-of-sight angles from the resolvers, relative to the aircraft body frame (FRD).</description>
      <field type="uint64_t" name="time_usec" units="us">Aircraft time since boot at the measurement.</field>
      <field type="float" name="azimuth_rad" units="rad">Line-of-sight azimuth from the body x-axis, positive to the right (clockwise seen from above).</field>
      <field type="float" name="elevation_rad" units="rad">Line-of-sight elevation above the body x-y plane, positive up; a station below the aircraft gives a negative value.</field>
      <field type="uint8_t" name="flags" enum="VORCAL_LOS_FLAGS" display="bitmask">Reading status bits (dimensionless).</field>
      <extensions/>
      <field type="uint8_t" name="target_id">Target the resolvers point at, as in VORCAL_LASER_RANGE.target_id (dimensionless).</field>
    </message>
    <message id="53002" name="VORCAL_VOR_RADIAL">
      <description>Radial measured by the aircraft VOR receiver.</description>
      <field type="uint64_t" name="time_usec" units="us">Aircraft time since boot at the measurement.</field>
      <field type="float" name="radial_deg" units="deg">Magnetic radial FROM the station, 0 to 360.</field>
      <field type="char[4]" name="ident">Station Morse ident, ASCII, not NUL-terminated when 4 characters long.</field>
      <field type="uint32_t" name="frequency_khz" units="kHz">Tuned frequency, e.g. 112300 for 112.30 MHz.</field>
      <field type="float" name="signal_dbm" units="dBm">Received signal level.</field>
      <field type="uint8_t" name="flags" enum="VORCAL_VOR_FLAGS" display="bitmask">Reading status bits (dimensionless).</field>
    </message>
    <message id="53010" name="VORCAL_FILTER_STATUS">
      <description>Health of one navigation filter in the gateway; one message per filter variant.</description>
      <field type="uint64_t" name="time_usec" units="us">Aircraft time since boot of the filter epoch.</field>
      <field type="uint8_t" name="filter_states" instance="true">Number of filter states, identifying the variant (20, 12 or 10); dimensionless.</field>
      <field type="float" name="sigma_cal_deg" units="deg">Calibration error standard deviation at the current bearing.</field>
      <field type="float" name="sigma_north_m" units="m">Standard deviation of the north position error.</field>
      <field type="float" name="sigma_east_m" units="m">Standard deviation of the east position error.</field>
      <field type="float" name="nees">Normalised estimation error squared of the last update, dimensionless.</field>
      <field type="uint32_t" name="gated">Measurements rejected by the innovation gate since start (count).</field>
      <field type="uint32_t" name="updates">Measurement updates applied since start (count).</field>
      <field type="uint8_t" name="flags" enum="VORCAL_FILTER_FLAGS" display="bitmask">Filter status bits (dimensionless).</field>
    </message>
    <message id="53011" name="VORCAL_PROFILE_POINT">
      <description>One bearing bin of the VOR error profile from one filter variant.</description>
      <field type="uint64_t" name="time_usec" units="us">Aircraft time since boot of the latest sample in the bin.</field>
      <field type="uint8_t" name="filter_states" instance="true">Number of filter states, identifying the variant (20, 12 or 10); dimensionless.</field>
      <field type="float" name="bearing_deg" units="deg">Centre of the bin: true bearing from the station to the aircraft.</field>
      <field type="float" name="error_deg" units="deg">Station error in the bin: radial minus reference bearing, after declination.</field>
      <field type="float" name="sigma_deg" units="deg">Standard deviation of error_deg.</field>
      <field type="uint16_t" name="bin_index">Index of the bearing bin, 0 at north (dimensionless).</field>
      <field type="uint16_t" name="count">Number of samples in the bin.</field>
      <extensions/>
      <field type="uint8_t" name="validity" enum="VORCAL_PROFILE_VALIDITY">Validity of this point.</field>
    </message>
  </messages>
</mavlink>
