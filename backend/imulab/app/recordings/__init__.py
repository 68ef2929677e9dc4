"""Recordings: an IMU's samples recorded live into the database in committed chunks.

A recording (``recordings`` row) collects the 0xC2 samples of a connected IMU
(``t, ax, ay, az, gx, gy, gz``: seconds, m/s^2, rad/s) for a number of
seconds. A background thread (:mod:`.recorder`) commits them about once a
second as ``recording_chunks`` rows (compressed float64 with a SHA-256), each
in one transaction with the recording's counters, so whatever happens to the
server every committed chunk stays and the counters always match the chunks.

Statuses: "recording" -> "complete" (the seconds were reached, or it was
stopped: ``end_reason`` says which) or "interrupted" (the device was unplugged
or failed, or the server stopped: the committed chunks are kept; a server
killed mid-recording leaves "recording", which the next start turns into
"interrupted"). An unplugged device interrupts the recording rather than
pausing it: the reconnected stream would continue after a gap, and a static
noise or calibration record with a hole in it is not one record any more.
``POST /api/recordings/{id}/capture`` turns a finished recording into a
6-channel capture (units "m/s^2|rad/s") for the noise analysis.
"""
