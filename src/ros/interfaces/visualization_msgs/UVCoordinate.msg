# Location within a texture, each in [0, 1].
float32 u
float32 v
