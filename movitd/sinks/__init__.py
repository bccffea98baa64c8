"""Where frame records go: UDP, serial, session files. Any number at once, from `outputs`."""
