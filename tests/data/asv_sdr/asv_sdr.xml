<?xml version="1.0"?>
<mavlink>
  <!-- Interface for interaction and configuration                -->
  <!-- of Software-defined radio payload                          -->
  <!-- Asv Soft contact info: https://github.com/asvol            -->
  <!-- company URL: https://github.com/asv-soft and asv.me        -->
  <!-- email contact: me@asv.me                                   -->
  <!-- mavlink MAV_TYPE: 251                                      -->
  <!-- mavlink MAV_CMD range:  13100 - 13199                      -->
  <!-- mavlink messages range: 13100 - 13199                      -->
  <include>common.xml</include>
   
    
  <enums>
    <!-- Asv SDR specific MAV_TYPE identity -->
    <enum name="MAV_TYPE">
      <entry value="251" name="MAV_TYPE_ASV_SDR_PAYLOAD">
        <description>Used to identify Software-defined radio payload in HEARTBEAT packet.</description>
      </entry>
    </enum>
    <!-- Asv SDR specific MAV_CMD_* commands -->
    <enum name="MAV_CMD">
      <entry value="13100" name="MAV_CMD_ASV_SDR_SET_MODE">
        <description>Start one of ASV_SDR_CUSTOM_MODE. Can be used in the mission protocol for SDR payloads.</description>
        <param index="1">Mode (uint32_t, see ASV_SDR_CUSTOM_MODE).</param>
        <param index="2">Frequency in Hz, 0-3 bytes of uint_64, ignored for IDLE mode (uint32).</param>
        <param index="3">Frequency in Hz, 4-7 bytes of uint_64, ignored for IDLE mode (uint32).</param>
        <param index="4">Record rate in Hz, ignored for IDLE mode (float).</param>
        <param index="5">Sending data thinning ratio. Each specified amount of recorded data will be skipped before it is sent over the communication channel. (uint32).</param>
        <param index="6">Estimated reference power in dBm. Needed to tune the internal amplifiers and filters (float).</param>
        <param index="7">Empty.</param>
      </entry>
      <entry value="13101" name="MAV_CMD_ASV_SDR_START_RECORD">
        <description>Start recoring data with unique name (max 28 chars). Can be used in the mission protocol for SDR payloads.</description>
        <param index="1">Record unique name: 0-3 chars (char[4]).</param>
        <param index="2">Record unique name: 4-7 chars (char[4]).</param>
        <param index="3">Record unique name: 8-11 chars (char[4]).</param>
        <param index="4">Record unique name: 12-15 chars (char[4]).</param>
        <param index="5">Record unique name: 16-19 chars (char[4]).</param>
        <param index="6">Record unique name: 20-23 chars (char[4]).</param>
        <param index="7">Record unique name: 24-27 chars (char[4]).</param>
      </entry>
      <entry value="13102" name="MAV_CMD_ASV_SDR_STOP_RECORD">
        <description>Stop recoring data. Can be used in the mission protocol for SDR payloads.</description>
        <param index="1">Empty.</param>
        <param index="2">Empty.</param>
        <param index="3">Empty.</param>
        <param index="4">Empty.</param>
        <param index="5">Empty.</param>
        <param index="6">Empty.</param>
        <param index="7">Empty.</param>
      </entry>
      <entry value="13103" name="MAV_CMD_ASV_SDR_SET_RECORD_TAG">
        <description>Set custom tag to current record. Can be used in the mission protocol for SDR payloads.</description>
        <param index="1">ASV_SDR_RECORD_TAG_TYPE (uint32).</param>
        <param index="2">Tag name: 0-3 chars (char[4]).</param>
        <param index="3">Tag name: 4-7 chars (char[4]).</param>
        <param index="4">Tag name: 8-11 chars (char[4]).</param>
        <param index="5">Tag name: 12-15 chars (char[4]).</param>
        <param index="6">Tag value data 0-3 bytes depends on the type of tag.</param>
        <param index="7">Tag value data 4-7 bytes depends on the type of tag.</param>
      </entry>
      <entry value="13104" name="MAV_CMD_ASV_SDR_SYSTEM_CONTROL_ACTION">
        <description>Send shutdown or reboot command. Can't be used in the mission protocol for SDR payloads.</description>
        <param index="1">ASV_SDR_SYSTEM_CONTROL_ACTION (uint32).</param>
        <param index="2">Empty.</param>
        <param index="3">Empty.</param>
        <param index="4">Empty.</param>
        <param index="5">Empty.</param>
        <param index="6">Empty.</param>
        <param index="7">Empty.</param>
      </entry>
      <entry value="13105" name="MAV_CMD_ASV_SDR_WAIT_VEHICLE_WAYPOINT">
        <description>Waiting for a vehicle mission waypoint point. Only used in the mission protocol for SDR payloads.</description>
        <param index="1">Waypoint index (uint32).</param>
        <param index="2">Empty.</param>
        <param index="3">Empty.</param>
        <param index="4">Empty.</param>
        <param index="5">Empty.</param>
        <param index="6">Empty.</param>
        <param index="7">Empty.</param>
      </entry>
      <entry value="13106" name="MAV_CMD_ASV_SDR_DELAY">
        <description>Waiting a certain amount of time. Only used in the mission protocol for SDR payloads.</description>
        <param index="1">Delay in ms (uint32).</param>
        <param index="2">Empty.</param>
        <param index="3">Empty.</param>
        <param index="4">Empty.</param>
        <param index="5">Empty.</param>
        <param index="6">Empty.</param>
        <param index="7">Empty.</param>
      </entry>
      <entry value="13107" name="MAV_CMD_ASV_SDR_START_MISSION">
        <description>Starting mission, uploaded to SDR payload. Can't be used in the mission protocol for SDR payloads.</description>
        <param index="1">Index of the task to start the mission (uint32).</param>
        <param index="2">Empty.</param>
        <param index="3">Empty.</param>
        <param index="4">Empty.</param>
        <param index="5">Empty.</param>
        <param index="6">Empty.</param>
        <param index="7">Empty.</param>
      </entry>
      <entry value="13108" name="MAV_CMD_ASV_SDR_STOP_MISSION">
        <description>Start mission, uploaded to SDR. Can't be used in the mission protocol for SDR payloads.</description>
        <param index="1">Empty.</param>
        <param index="2">Empty.</param>
        <param index="3">Empty.</param>
        <param index="4">Empty.</param>
        <param index="5">Empty.</param>
        <param index="6">Empty.</param>
        <param index="7">Empty.</param>
      </entry>
      <entry value="13109" name="MAV_CMD_ASV_SDR_START_CALIBRATION">
        <description>Start calibration process. Can't be used in the mission protocol for SDR payloads.</description>
        <param index="1">Empty.</param>
        <param index="2">Empty.</param>
        <param index="3">Empty.</param>
        <param index="4">Empty.</param>
        <param index="5">Empty.</param>
        <param index="6">Empty.</param>
        <param index="7">Empty.</param>
      </entry>
      <entry value="13110" name="MAV_CMD_ASV_SDR_STOP_CALIBRATION">
        <description>Stop calibration process. Can't be used in the mission protocol for SDR payloads.</description>
        <param index="1">Empty.</param>
        <param index="2">Empty.</param>
        <param index="3">Empty.</param>
        <param index="4">Empty.</param>
        <param index="5">Empty.</param>
        <param index="6">Empty.</param>
        <param index="7">Empty.</param>
      </entry>
    </enum>
    <enum name="ASV_SDR_MISSION_STATE">
      <description>State of the current mission (unit8_t).</description>
      <entry value="1" name="ASV_SDR_MISSION_STATE_IDLE">
        <description>Do nothing</description>
      </entry>
      <entry value="2" name="ASV_SDR_MISSION_STATE_PROGRESS">
        <description>Mission in progress</description>
      </entry>
      <entry value="3" name="ASV_SDR_MISSION_STATE_ERROR">
        <description>Mission failed</description>
      </entry>
    </enum>
    
    <enum name="ASV_SDR_RECORD_TAG_TYPE">
      <description>Specifies the datatype of a record tag (unit8_t).</description>
      <entry value="1" name="ASV_SDR_RECORD_TAG_TYPE_UINT64">
        <description>64-bit unsigned integer</description>
      </entry>
      <entry value="2" name="ASV_SDR_RECORD_TAG_TYPE_INT64">
        <description>64-bit signed integer</description>
      </entry>
      <entry value="3" name="ASV_SDR_RECORD_TAG_TYPE_REAL64">
        <description>64-bit floating-point</description>
      </entry>
      <entry value="4" name="ASV_SDR_RECORD_TAG_TYPE_STRING8">
        <description>String type terminated by NULL if the length is less than 8 human-readable chars and WITHOUT null termination (NULL) byte if the length is exactly 8 chars.</description>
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
<!--      <entry value="13138" name="ASV_SDR_CUSTOM_MODE_DME"/>-->
<!--      <entry value="13139" name="ASV_SDR_CUSTOM_MODE_MARKER"/>-->
<!--      <entry value="13140" name="ASV_SDR_CUSTOM_MODE_RDF"/>-->
<!--      <entry value="13141" name="ASV_SDR_CUSTOM_MODE_GBAS"/>-->
<!--      <entry value="13142" name="ASV_SDR_CUSTOM_MODE_SPECTRUM"/>-->
    </enum>
    <enum name="ASV_SDR_CUSTOM_MODE_FLAG">
      <description>These flags encode supported mode.[!THIS_IS_ENUM_FLAG!]</description>
      <entry value="1" name="ASV_SDR_CUSTOM_MODE_FLAG_LLZ"/>
      <entry value="2" name="ASV_SDR_CUSTOM_MODE_FLAG_GP"/>
      <entry value="4" name="ASV_SDR_CUSTOM_MODE_FLAG_VOR"/>
<!--      <entry value="8" name="ASV_SDR_SUPPORT_MODE_DME"/>-->
<!--      <entry value="16" name="ASV_SDR_SUPPORT_MODE_MARKER"/>-->
<!--      <entry value="32" name="ASV_SDR_SUPPORT_MODE_RDF"/>-->
<!--      <entry value="64" name="ASV_SDR_SUPPORT_MODE_GBAS"/>-->
<!--      <entry value="128" name="ASV_SDR_SUPPORT_MODE_SPECTRUM"/>-->
    </enum>
    
    
    
    <enum name="ASV_SDR_REQUEST_ACK">
      <description>ACK / NACK / ERROR values as a result of ASV_SDR_*_REQUEST or ASV_SDR_*_DELETE commands.</description>
      <entry name="ASV_SDR_REQUEST_ACK_OK">
        <description>Request is ok.</description>
      </entry>
      <entry name="ASV_SDR_REQUEST_ACK_IN_PROGRESS">
        <description>Command already in progress.</description>
      </entry>
      <entry name="ASV_SDR_REQUEST_ACK_FAIL">
        <description>Command error.</description>
      </entry>
      <entry name="ASV_SDR_REQUEST_ACK_NOT_SUPPORTED">
        <description>Not supported command.</description>
      </entry>
    </enum>
    
    <enum name="ASV_SDR_SYSTEM_CONTROL_ACTION">
      <description>SDR system control actions [!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <entry name="ASV_SDR_SYSTEM_CONTROL_ACTION_REBOOT">
        <description>Request system reboot [!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      </entry>
      <entry name="ASV_SDR_SYSTEM_CONTROL_ACTION_SHUTDOWN">
        <description>Request system shutdown [!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      </entry>
      <entry name="ASV_SDR_SYSTEM_CONTROL_ACTION_RESTART">
        <description>Request software reboot [!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      </entry>
    </enum>
    
    <enum name="ASV_SDR_CALIB_STATE">
      <description>Status of calibration process.</description>
      <entry name="ASV_SDR_CALIB_STATE_NOT_SUPPORTED">
        <description>Calibration not supported by device. Commands MAV_CMD_ASV_SDR_START_CALIBRATION and MAV_CMD_ASV_SDR_STOP_CALIBRATION not supported.</description>
      </entry>
      <entry name="ASV_SDR_CALIB_STATE_OK">
        <description>Normal measure mode. Calibration table USED for measures.</description>
      </entry>
      <entry name="ASV_SDR_CALIB_STATE_PROGRESS">
        <description>Calibration progress started. Table NOT! used for calculating values. All measures send as raw values.</description>
      </entry>
    </enum>

    <enum name="ASV_SDR_SIGNAL_FORMAT">
      <description>SDR signal transmition data type</description>
      <entry name="ASV_SDR_SIGNAL_FORMAT_RANGE_FLOAT_8BIT">
        <description>Write a value as a fraction between a given minimum and maximum. Uses 8 bits so we have '256' steps between min and max.</description>
      </entry>
      <entry name="ASV_SDR_SIGNAL_FORMAT_RANGE_FLOAT_16BIT">
        <description>Write a value as a fraction between a given minimum and maximum. Uses 16 bits so we have '65535' steps between min and max.</description>
      </entry>
      <entry name="ASV_SDR_SIGNAL_FORMAT_FLOAT">
        <description>Write a value as a float. Uses 32 bits.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="13100" name="ASV_SDR_OUT_STATUS">
      <description>SDR payload status message. Send with 1 Hz frequency [!WRAP_TO_V2_EXTENSION_PACKET!].</description>
      <field type="uint64_t" name="supported_modes" enum="ASV_SDR_CUSTOM_MODE_FLAG">Supported ASV_SDR_CUSTOM_MODE.</field>
      <field type="uint16_t" name="record_count">Number of records in storage.</field>
      <field type="uint64_t" name="size" units="bytes">Total storage size in bytes.</field>
      <field type="uint8_t[16]" name="current_record_guid">Record GUID. Also by this field we can understand if the data is currently being recorded (GUID!=0x00) or not (GUID==0x00).</field>
      <field type="uint8_t" name="current_record_mode" enum="ASV_SDR_CUSTOM_MODE">Current record mode (record data type).</field>
      <field type="char[28]" name="current_record_name">Record name, terminated by NULL if the length is less than 28 human-readable chars and WITHOUT null termination (NULL) byte if the length is exactly 28 chars - applications have to provide 28+1 bytes storage if the name is stored as string. If the data is currently not being recorded, than return null; </field>
      <field type="uint8_t" name="mission_state" enum="ASV_SDR_MISSION_STATE">Mission state.</field>
      <field type="uint16_t" name="current_mission_index">Current mission index.</field>
      <extensions/>
      <field type="uint8_t" name="calib_state" enum="ASV_SDR_CALIB_STATE">Calibration status.</field>
      <field type="uint16_t" name="calib_table_count">Number of calibration tables.</field>
      <field type="float" name="ref_power">Estimated reference power in dBm. Entered in MAV_CMD_ASV_SDR_SET_MODE command.</field>
      <field type="float" name="signal_overflow">Input path signal overflow indicator. Relative value from 0.0 to 1.0.</field>
    </message>
    <!-- ASV_SDR_RECORD_* 13101-13109 -->
    <message id="13101" name="ASV_SDR_RECORD_REQUEST">
      <description>Request list of ASV_SDR_RECORD from the system/component.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="target_system">System ID</field>
      <field type="uint8_t" name="target_component">Component ID</field>
      <field type="uint16_t" name="request_id">Specifies a unique number for this request. This allows the response packet to be identified.</field>
      <field type="uint16_t" name="skip">Specifies the start index of the records to be sent in the response.</field>
      <field type="uint16_t" name="count">Specifies the number of records to be sent in the response after the skip index.</field>
    </message>
    <message id="13102" name="ASV_SDR_RECORD_RESPONSE">
      <description>Response for ASV_SDR_RECORD_REQUEST request. If success, device additional send ASV_SDR_RECORD items from start to stop index.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="result" enum="ASV_SDR_REQUEST_ACK">Result code.</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
      <field type="uint16_t" name="items_count">Number of items ASV_SDR_RECORD for transmition after this request with success result code (depended from request).</field>
    </message>
    <message id="13103" name="ASV_SDR_RECORD">
      <description>SDR payload record info.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t[16]" name="record_guid">Record GUID. Generated by payload after the start of recording.</field>
      <field type="char[28]" name="record_name">Record name, terminated by NULL if the length is less than 28 human-readable chars and WITHOUT null termination (NULL) byte if the length is exactly 28 chars - applications have to provide 28+1 bytes storage if the name is stored as string.</field>
      <field type="uint32_t" name="data_type" enum="ASV_SDR_CUSTOM_MODE">Record data type(it is also possible to know the type of data inside the record by cast enum to int).</field>
      <field type="uint64_t" name="frequency" >Reference frequency in Hz, specified by MAV_CMD_ASV_SDR_SET_MODE command.</field>
      <field type="uint64_t" name="created_unix_us" units="us">Created timestamp (UNIX epoch time).</field>
      <field type="uint32_t" name="duration_sec" units="sec">Record duration in sec.</field>
      <field type="uint16_t" name="tag_count">Tag items count.</field>
      <field type="uint32_t" name="data_count">Data items count.</field>
      <field type="uint32_t" name="size" units="bytes">Total data size of record with all data items and tags.</field>
    </message>
    <message id="13104" name="ASV_SDR_RECORD_DELETE_REQUEST">
      <description>Request to delete ASV_SDR_RECORD items from the system/component.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint16_t" name="request_id">Specifies a unique number for this request. This allows the response packet to be identified.</field>
      <field type="uint8_t[16]" name="record_guid">Specifies GUID of the record to be deleted.</field>
    </message>
    <message id="13105" name="ASV_SDR_RECORD_DELETE_RESPONSE">
      <description>Response for ASV_SDR_RECORD_DELETE_REQUEST.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="result" enum="ASV_SDR_REQUEST_ACK">Result code.</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
      <field type="uint8_t[16]" name="record_guid">Specifies the GUID of the record that was deleted.</field>
    </message>
    <!-- ASV_SDR_RECORD_TAG_* 13110-13119-->
    <message id="13110" name="ASV_SDR_RECORD_TAG_REQUEST">
      <description>Request list of ASV_SDR_RECORD_TAG from the system/component.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="target_system">System ID</field>
      <field type="uint8_t" name="target_component">Component ID</field>
      <field type="uint16_t" name="request_id">Request unique number. This is to allow the response packet to be detected.</field>
      <field type="uint8_t[16]" name="record_guid">Specifies the GUID of the record.</field>
      <field type="uint16_t" name="skip">Specifies the start index of the tag to be sent in the response.</field>
      <field type="uint16_t" name="count">Specifies the number of tag to be sent in the response after the skip index.</field>
    </message>
    <message id="13111" name="ASV_SDR_RECORD_TAG_RESPONSE">
      <description>Response for ASV_SDR_RECORD_TAG_REQUEST. If success, device additional send ASV_SDR_RECORD_TAG items from start to stop index.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="result" enum="ASV_SDR_REQUEST_ACK">Result code.</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
      <field type="uint16_t" name="items_count">Number of items ASV_SDR_RECORD_TAG for transmition after this request with success result code (depended from request).</field>
    </message>
    <message id="13112" name="ASV_SDR_RECORD_TAG">
      <description>Request to read info with either tag_index and record_index from the system/component.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t[16]" name="record_guid">Record GUID.</field>
      <field type="uint8_t[16]" name="tag_guid">Tag GUID.</field>
      <field type="char[16]" name="tag_name">Tag name, terminated by NULL if the length is less than 16 human-readable chars and WITHOUT null termination (NULL) byte if the length is exactly 16 chars - applications have to provide 16+1 bytes storage if the ID is stored as string</field>
      <field type="uint8_t" name="tag_type" enum="ASV_SDR_RECORD_TAG_TYPE">Tag type.</field>
      <field type="uint8_t[8]" name="tag_value">Tag value, depends on the type of tag.</field>
    </message>
    <message id="13113" name="ASV_SDR_RECORD_TAG_DELETE_REQUEST">
      <description>Request to delete ASV_SDR_RECORD_TAG from the system/component.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
      <field type="uint8_t[16]" name="record_guid">Record GUID.</field>
      <field type="uint8_t[16]" name="tag_guid">Tag GUID.</field>
    </message>
    <message id="13114" name="ASV_SDR_RECORD_TAG_DELETE_RESPONSE">
      <description>Response for ASV_SDR_RECORD_TAG_DELETE_REQUEST.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="result" enum="ASV_SDR_REQUEST_ACK">Result code.</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
      <field type="uint8_t[16]" name="record_guid">Record GUID.</field>
      <field type="uint8_t[16]" name="tag_guid">Tag GUID.</field>
    </message>
    <!-- ASV_SDR_RECORD_DATA_* 13120-13123-->
    <message id="13120" name="ASV_SDR_RECORD_DATA_REQUEST">
      <description>Request list of ASV_SDR_RECORD_DATA_* items from the system/component.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="target_system">System ID</field>
      <field type="uint8_t" name="target_component">Component ID</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
      <field type="uint8_t[16]" name="record_guid">Record GUID.</field>
      <field type="uint32_t" name="skip">Specifies the start index of the tag to be sent in the response.</field>
      <field type="uint32_t" name="count">Specifies the number of tag to be sent in the response after the skip index.</field>
    </message>
    <message id="13121" name="ASV_SDR_RECORD_DATA_RESPONSE">
      <description>Response for ASV_SDR_RECORD_DATA_REQUEST. If success, device additional send ASV_SDR_RECORD_DATA_* items from start to stop index.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="result" enum="ASV_SDR_REQUEST_ACK">Result code.</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
      <field type="uint8_t[16]" name="record_guid">Record GUID.</field>
      <field type="uint32_t" name="data_type" enum="ASV_SDR_CUSTOM_MODE">Record data type(it is also possible to know the type of data inside the record by cast enum to int).</field>
      <field type="uint32_t" name="items_count">Number of items ASV_SDR_RECORD_DATA_* for transmition after this request with success result code (depended from request).</field>
    </message>

    <!-- ASV_SDR_CALIB_* 13124-13129-->
    <message id="13124" name="ASV_SDR_CALIB_ACC">
      <description>Response for ASV_SDR_CALIB_* requests. Result from ASV_SDR_CALIB_TABLE_READ, ASV_SDR_CALIB_TABLE_ROW_READ, ASV_SDR_CALIB_TABLE_UPLOAD_START messages.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
      <field type="uint8_t" name="result" enum="ASV_SDR_REQUEST_ACK">Result code.</field>
    </message>
    <message id="13125" name="ASV_SDR_CALIB_TABLE_READ">
      <description>Request to read ASV_SDR_CALIB_TABLE from the system/component. If success, device send ASV_SDR_CALIB_TABLE or ASV_SDR_CALIB_ACC, when error occured.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="target_system">System ID</field>
      <field type="uint8_t" name="target_component">Component ID</field>
      <field type="uint16_t" name="table_index">Table index.</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
    </message>
    <message id="13126" name="ASV_SDR_CALIB_TABLE">
      <description>Calibration table info.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint16_t" name="table_index">Table index.</field>
      <field type="char[28]" name="table_name">Table name, terminated by NULL if the length is less than 28 human-readable chars and WITHOUT null termination (NULL) byte if the length is exactly 28 chars - applications have to provide 28+1 bytes storage if the name is stored as string.</field>
      <field type="uint16_t" name="row_count">Specifies the number of ROWs in the table.</field>
      <field type="uint64_t" name="created_unix_us" units="us">Updated timestamp (UNIX epoch time).</field>
    </message>
    <message id="13127" name="ASV_SDR_CALIB_TABLE_ROW_READ">
      <description>Request to read ASV_SDR_CALIB_TABLE_ROW from the system/component. If success, device send ASV_SDR_CALIB_TABLE_ROW or ASV_SDR_CALIB_ACC, when error occured.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
      <field type="uint16_t" name="table_index">Table index.</field>
      <field type="uint16_t" name="row_index">ROW index.</field>
    </message>
    <message id="13128" name="ASV_SDR_CALIB_TABLE_ROW">
      <description>Calibration ROW content.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint16_t" name="table_index">Table index.</field>
      <field type="uint16_t" name="row_index">ROW index.</field>
      <field type="uint64_t" name="ref_freq" >Reference frequency in Hz.</field>
      <field type="float" name="ref_power">Reference power in dBm.</field>
      <field type="float" name="ref_value">Reference value.</field>
      <field type="float" name="adjustment">Adjustment for measured value (ref_value = measured_value + adjustment)</field>
    </message>
    <message id="13129" name="ASV_SDR_CALIB_TABLE_UPLOAD_START">
      <description>Start uploading process. After that payload must send ASV_SDR_CALIB_TABLE_UPLOAD_READ_CALLBACK to client for reading table rows row_count times. Process end by payload with ASV_SDR_CALIB_ACC. [!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint16_t" name="table_index">Table index.</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request. This allows the response to be matched to the correct request.</field>
      <field type="uint16_t" name="row_count">Specifies the number of ROWs in the table.</field>
      <field type="uint64_t" name="created_unix_us" units="us">Current timestamp (UNIX epoch time).</field>
    </message>
    <message id="13130" name="ASV_SDR_CALIB_TABLE_UPLOAD_READ_CALLBACK">
      <description>Read ASV_SDR_CALIB_TABLE_ROW callback from payload server to client. [!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint16_t" name="request_id">Specifies the unique number of the original request from ASV_SDR_CALIB_TABLE_UPLOAD_START. This allows the response to be matched to the correct request.</field>
      <field type="uint16_t" name="table_index">Table index.</field>
      <field type="uint16_t" name="row_index">ROW index.</field>
    </message>
    
    <!-- ASV_SDR_SIGNAL_* 13131-13134-->
    <message id="13134" name="ASV_SDR_SIGNAL_RAW">
      <description>Raw signal data for visualization.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
      <field type="char[8]" name="signal_name">Signal name, terminated by NULL if the length is less than 8 human-readable chars and WITHOUT null termination (NULL) byte if the length is exactly 16 chars - applications have to provide 8+1 bytes storage if the ID is stored as string</field>
      <field type="uint64_t" name="time_unix_usec" units="us">Timestamp (UNIX epoch time) for current set of measures.</field>
      <field type="uint8_t" name="format" enum="ASV_SDR_SIGNAL_FORMAT">Format of one measure.</field>
      <field type="uint16_t" name="start">Start index of measure set.</field>
      <field type="uint8_t" name="count">Measures count in this packet.</field>
      <field type="uint16_t" name="total">Total points in set.</field>
      <field type="float" name="min">Min value of set.</field>
      <field type="float" name="max">Max value of set.</field>
      <field type="uint8_t[200]" name="data">Data set of points.</field>
    </message>
    
    <!-- ASV_SDR_RECORD_DATA_* 13135-13198 for 64 types of data in future-->
    <message id="13135" name="ASV_SDR_RECORD_DATA_LLZ">
      <description>LLZ reciever record data.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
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
      <!-- Course measure data -->
      <field type="float" name="crs_power" units="dBm">Input power of course.</field>
      <field type="int16_t" name="crs_carrier_offset" units="Hz">Carrier frequency offset of course.</field>
      <field type="float" name="crs_am_90" units="%">Aplitude modulation of 90Hz of course.</field>
      <field type="int16_t" name="crs_freq_90" units="Hz">Frequency offset of signal 90 Hz of course.</field>
      <field type="float" name="crs_am_150" units="%">Aplitude modulation of 150Hz of course.</field>
      <field type="int16_t" name="crs_freq_150" units="Hz">Frequency offset of signal 150 Hz of course.</field>
      <!-- Clearance measure data -->
      <field type="float" name="clr_power" units="dBm">Input power of clearance.</field>
      <field type="int16_t" name="clr_carrier_offset" units="Hz">Carrier frequency offset of clearance.</field>
      <field type="float" name="clr_am_90" units="%">Aplitude modulation of 90Hz of clearance.</field>
      <field type="int16_t" name="clr_freq_90" units="Hz">Frequency offset of signal 90 Hz of clearance.</field>
      <field type="float" name="clr_am_150" units="% E2">Aplitude modulation of 150Hz of clearance.</field>
      <field type="int16_t" name="clr_freq_150" units="Hz">Frequency offset of signal 150 Hz of clearance.</field>
      <!-- Total measure data -->
      <field type="uint64_t" name="total_freq" units="Hz">Measured frequency.</field>
      <field type="int16_t" name="total_carrier_offset" units="Hz">Total carrier frequency offset.</field>
      <field type="float" name="total_power" units="dBm">Total input power.</field>
      <field type="float" name="total_field_strength" units="uV/m">Total field strength.</field>
      
      <field type="float" name="total_am_90" units="%">Total aplitude modulation of 90Hz.</field>
      <field type="int16_t" name="total_freq_90" units="Hz">Total frequency offset of signal 90 Hz.</field>
      
      <field type="float" name="total_am_150" units="%">Total aplitude modulation of 150Hz.</field>
      <field type="int16_t" name="total_freq_150" units="Hz">Total frequency offset of signal 150 Hz.</field>

      <field type="float" name="phi_90_crs_vs_clr" units="deg"> Phase difference 90 Hz clearance and cource</field>
      <field type="float" name="phi_150_crs_vs_clr" units="deg">Phase difference 150 Hz clearance and cource.</field>

      <field type="float" name="code_id_am_1020" units="%">Total aplitude modulation of 90Hz.</field>
      <field type="int16_t" name="code_id_freq_1020" units="Hz">Total frequency offset of signal 90 Hz.</field>
      <field type="char[4]" name="code_id" units="Letters">Code identification</field>

      <field type="int16_t" name="measure_time" units="ms">Measure time.</field>
    </message>

    <message id="13136" name="ASV_SDR_RECORD_DATA_GP">
      <description>GP reciever record data.[!WRAP_TO_V2_EXTENSION_PACKET!]</description>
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
      <!-- Course measure data -->
      <field type="float" name="crs_power" units="dBm">Input power of course.</field>
      <field type="int16_t" name="crs_carrier_offset" units="Hz">Carrier frequency offset of course.</field>
      <field type="float" name="crs_am_90" units="%">Aplitude modulation of 90Hz of course.</field>
      <field type="int16_t" name="crs_freq_90" units="Hz">Frequency offset of signal 90 Hz of course.</field>
      <field type="float" name="crs_am_150" units="%">Aplitude modulation of 150Hz of course.</field>
      <field type="int16_t" name="crs_freq_150" units="Hz">Frequency offset of signal 150 Hz of course.</field>
      <!-- Clearance measure data -->
      <field type="float" name="clr_power" units="dBm">Input power of clearance.</field>
      <field type="int16_t" name="clr_carrier_offset" units="Hz">Carrier frequency offset of clearance.</field>
      <field type="float" name="clr_am_90" units="%">Aplitude modulation of 90Hz of clearance.</field>
      <field type="int16_t" name="clr_freq_90" units="Hz">Frequency offset of signal 90 Hz of clearance.</field>
      <field type="float" name="clr_am_150" units="% E2">Aplitude modulation of 150Hz of clearance.</field>
      <field type="int16_t" name="clr_freq_150" units="Hz">Frequency offset of signal 150 Hz of clearance.</field>
      <!-- Total measure data -->
      <field type="uint64_t" name="total_freq" units="Hz">Measured frequency.</field>
      <field type="int16_t" name="total_carrier_offset" units="Hz">Total carrier frequency offset.</field>
      <field type="float" name="total_power" units="dBm">Total input power.</field>
      <field type="float" name="total_field_strength" units="uV/m">Total field strength.</field>

      <field type="float" name="total_am_90" units="%">Total aplitude modulation of 90Hz.</field>
      <field type="int16_t" name="total_freq_90" units="Hz">Total frequency offset of signal 90 Hz.</field>

      <field type="float" name="total_am_150" units="%">Total aplitude modulation of 150Hz.</field>
      <field type="int16_t" name="total_freq_150" units="Hz">Total frequency offset of signal 150 Hz.</field>

      <field type="float" name="phi_90_crs_vs_clr" units="deg"> Phase difference 90 Hz clearance and cource</field>
      <field type="float" name="phi_150_crs_vs_clr" units="deg">Phase difference 150 Hz clearance and cource.</field>

      <field type="int16_t" name="measure_time" units="ms">Measure time.</field>
    </message>
    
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
