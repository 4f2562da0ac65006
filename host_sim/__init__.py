"""host_sim: the 2D navigation world, its sensors, the expert, and the C binding."""
