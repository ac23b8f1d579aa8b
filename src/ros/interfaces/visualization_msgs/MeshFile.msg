# A mesh file sent within a message.
string filename
uint8[] data
