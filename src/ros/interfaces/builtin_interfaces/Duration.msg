# A span of time: whole seconds and nanoseconds.
int32 sec
uint32 nanosec
