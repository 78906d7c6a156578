"""Multi-frame messages: J1939-21 TP and ETP sessions, NMEA 2000 fast packets."""
