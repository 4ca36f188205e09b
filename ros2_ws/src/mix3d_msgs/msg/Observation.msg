# Synchronised multi-view observation, as prepared by camera_node for the policy.
std_msgs/Header header             # stamp = capture time (stamp of the reference view)
string[] view_names                # order = policy camera order
sensor_msgs/Image[] images         # rgb8, already resized for the policy
sensor_msgs/JointState joint_state # latest joint state at capture time (may be empty)
