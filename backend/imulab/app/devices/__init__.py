"""Devices in the service: list, connect and disconnect instruments; live data over a WebSocket.

The device layer (:mod:`imulab.devices`, free of the web stack) does the
talking; this domain adapts its :class:`~imulab.devices.manager.DeviceManager`
(``app.state.devices``, started and stopped with the app) to REST and to
browsers. Recording into the database is :mod:`imulab.app.recordings`.

Roles: any role reads (GET /api/devices, the live WebSocket); connecting and
disconnecting a port changes the bench and needs technician, supervisor or
admin. Production fixtures (role "fixture") record from the connected devices
but do not connect or disconnect them: a fixture script that opened arbitrary
ports on the workbench host would be the wrong division of trust.
"""
