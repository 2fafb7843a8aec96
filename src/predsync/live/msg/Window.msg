# predsync_msgs/msg/Window: one stamped message on the edge sender -> receiver.
# The window of the exact method holds Z_sender(stamp, h), h = tau .. tau + rows - 1,
# as a row-major float64 array of shape (rows, q); the other methods send xi(stamp), shape (q).
uint32 sender        # node id of the sender (0: the exosystem)
uint32 receiver      # node id of the receiver
int64 stamp          # the sender's step counter k when it sent the message
uint32[] shape       # the payload's shape: [rows, q] or [q]
float64[] data       # the payload, row-major
