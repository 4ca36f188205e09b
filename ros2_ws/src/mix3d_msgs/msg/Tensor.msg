# One dense tensor, row-major (C order), little-endian raw bytes.
std_msgs/Header header   # stamp = capture time of the source observation
string name              # e.g. "geometry", "cond.0", "cond_mask.0"
string dtype             # numpy dtype name: float32, float16, bfloat16, uint8, bool, int64, ...
uint32[] shape
uint8[] data
