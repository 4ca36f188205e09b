# Episode lifecycle event published by the robot side / task runner.
uint8 START=0
uint8 END=1
uint8 STEP=2

std_msgs/Header header
string episode_id
string task
string instruction
int64 seed
uint8 event
bool success
uint32 steps
