# Several tensors computed from the same observation (e.g. conditioning tokens + masks).
std_msgs/Header header   # stamp = capture time of the source observation
Tensor[] tensors
