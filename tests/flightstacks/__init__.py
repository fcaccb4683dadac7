"""Real flight stacks (ArduCopter SITL, PX4 SITL) flying the bridged vehicle."""
