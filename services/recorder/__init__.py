"""Recorder: the bus into rotating MCAP files, byte-for-byte; read back by `biomow replay` and `biomow record info`."""
