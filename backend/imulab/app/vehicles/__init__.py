"""Vehicles: a flight controller's parameters, and an approved calibration written into it and verified.

``GET /api/devices/{id}/parameters`` and ``POST /api/calibrations/{id}/apply``
(docs/vehicles.md). The parameter set is the px4 / ardupilot export of the
calibration (:mod:`.params`), renamed to the IMU instance it was taken on;
every write and read-back is kept in ``vehicle_writes`` and the audit log.
"""
