"""sim_mock: the hardware-free backend of gpdap (MuJoCo world, mock PiPER firmware, mock D405)."""
