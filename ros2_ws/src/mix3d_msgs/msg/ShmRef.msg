# Where a message published through shared memory lies (same-host links of the policy graph).
# The payload is the CDR of a `message_type` message in slot `slot` of segment `segment`; a reader
# uses it only while the slot's generation still equals `generation` (else it was overwritten).
std_msgs/Header header   # the payload message's stamp
string message_type      # e.g. mix3d_msgs/msg/TensorBundle
string host              # kernel boot id of the publisher: a reader on another host uses DDS
string segment           # POSIX shared-memory name (/dev/shm/<segment>)
uint32 publisher_pid
uint32 slot
uint64 offset            # payload start in the segment (bytes)
uint64 size              # payload bytes
uint64 sequence          # the publisher's message count on this link
uint64 generation        # the slot's generation when the payload was complete
