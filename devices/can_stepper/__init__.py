"""CiA 402 stepper drives over CAN: codec, drive emulator, canopen master, hub, graph nodes."""
