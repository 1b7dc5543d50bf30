"""The control laws: pure math on numpy arrays. No I/O, no asyncio, no clock, no config files."""
