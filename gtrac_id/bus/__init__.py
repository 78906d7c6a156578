"""The G-trac bus: its canonical channels and their encoding into the messages of the DBC."""
