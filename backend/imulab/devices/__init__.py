"""Device layer: the 3DM-GX3-25 driver, NMEA GPS and simulators speaking the same bytes."""
