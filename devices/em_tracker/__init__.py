"""NDI Aurora EM tracker: NDI Combined API codec, emulator, driver and graph nodes."""
