# Status of all winch drives on the bus.
std_msgs/Header header

DriveStatus[] drives
bool enabled            # all drives in Operation Enabled and following commands
bool holding            # the driver holds the last position (command timeout, fault or halt)
float64 bus_load        # computed CAN bus load of the configured cycle [0..1]
string message          # why the driver is not enabled / holding, empty when all is well
