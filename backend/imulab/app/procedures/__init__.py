"""Guided calibrations: six-face, rate-table and thermal procedures as persisted state machines.

* ``service.py``: the state machine (every transition committed) and the
  result, stored through the same code as the calibration REST endpoints;
* ``engine.py``: the live side, one runner thread per active procedure fed by
  the IMU's samples (``app.state.devices``), resumed after a restart;
  ``relay.py`` the same for an API process whose devices a station owns;
  ``runtime.py`` picks one for the app (``app.state.procedures``);
* ``slots.py``: a procedure's units (docs/batches.md): every procedure has
  slots, one unit is the one-slot case; which slots a step captures, partial
  retakes, dropping a slot; ``slot_runner.py`` the runners' side (one feed per
  slot, every slot's IMU read at once); ``results.py`` what a slot's stored
  calibration records (the batch and slot);
* ``transitions.py``: what the kinds' state machines share (load, move, positioning);
* ``detect.py``: "is the unit in place and still / is the table at the rate",
  and the checks of one capture;
* ``plans.py``: the steps, their order, instructions and capture lengths;
* thermal (docs/method.md §7): ``thermal_plan.py`` (setpoints or a ramp, the
  estimated end), ``thermal_runner.py`` (chamber, soak, temperatures; its own
  runner thread), ``thermal_service.py`` (its transitions, the fit stored on
  finish).

REST (docs/contract.md §2.4): ``POST /api/units/{serial}/procedures``, ``POST /api/procedures`` (slots),
``GET /api/procedures/{id}``, ``POST /api/procedures/{id}/actions``; also
``GET /api/units/{serial}/procedures``, ``GET /api/procedures?active=true``,
``GET /api/procedures/{id}/events``.
"""
