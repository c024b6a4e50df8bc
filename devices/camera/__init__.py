"""Tip camera: MJPEG over HTTP (codec, emulator, driver, graph nodes, `hil serve camera`)."""
