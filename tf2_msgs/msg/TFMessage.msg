# A set of transforms between named frames (the /tf and /tf_static stream of tf2).
#
# The field is the one of ROS 2's tf2_msgs/msg/TFMessage, so this type's hash (RIHS01) is the
# upstream one and RViz, Foxglove and tf2 listeners take the messages as their own.
geometry_msgs/TransformStamped[] transforms
