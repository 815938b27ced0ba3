"""Hardware adapters: serial links, XBee frames, Firebird V driver, cameras."""
