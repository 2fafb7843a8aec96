# predsync_msgs/msg/ClockSync: one two-way time transfer between an agent and the exosystem.
# The agent sends a request (t1 set) on /predsync/clock/request; the exosystem answers on
# /predsync/clock/reply_<node> with t1 echoed and t2, t3 set. Readings of each side's own
# clock, nanoseconds; the offset is ((t2 - t1) + (t3 - t4)) / 2 with t4 the reply's arrival.
uint32 node          # the agent that asked
uint32 seq           # its request counter
int64 t1             # agent's clock: request sent
int64 t2             # exosystem's clock: request received (0 in a request)
int64 t3             # exosystem's clock: reply sent (0 in a request)
