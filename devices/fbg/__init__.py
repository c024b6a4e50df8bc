"""FBG interrogator: Smart Fibres SmartScan UDP peak data (codec, emulator, driver, nodes)."""
