# Status of one EPOS4 drive (CiA 301/402), as seen by the CANopen master.

# CiA 402 power state machine states (statusword decoding, CiA 402 §6.3)
uint8 STATE_UNKNOWN=0
uint8 STATE_NOT_READY_TO_SWITCH_ON=1
uint8 STATE_SWITCH_ON_DISABLED=2
uint8 STATE_READY_TO_SWITCH_ON=3
uint8 STATE_SWITCHED_ON=4
uint8 STATE_OPERATION_ENABLED=5
uint8 STATE_QUICK_STOP_ACTIVE=6
uint8 STATE_FAULT_REACTION_ACTIVE=7
uint8 STATE_FAULT=8

uint8 node_id            # CANopen node id (1..127)
string name              # winch name, e.g. winch_1
string nmt_state         # NMT state: INITIALISING, PRE-OPERATIONAL, OPERATIONAL, STOPPED, LOST
uint8 state              # CiA 402 state (STATE_* above)
string state_name        # CiA 402 state, readable
uint16 statusword        # object 0x6041, raw
uint16 error_code        # last EMCY / 0x603F error code, 0 = none
string error_name        # readable name of error_code, empty if none
int32 position_actual    # object 0x6064 [inc]
int32 position_target    # last target sent by RPDO [inc]
float64 current          # motor current actual [A]
bool limit_negative      # optical cable-range sensor, short end (0x60FD bit 0)
bool limit_positive      # optical cable-range sensor, long end (0x60FD bit 1)
float64 heartbeat_age    # time since the last heartbeat/boot-up of this node [s]; inf = never
