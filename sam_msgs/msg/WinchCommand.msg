# Desired cable lengths, one per winch in drive order (node_ids of sam-winch-driver).
std_msgs/Header header

float64[] length    # desired cable length l_i [m], within [cable.length_min, cable.length_max]
float64[] velocity  # feed-forward cable rate dl_i/dt [m/s]; empty = none
