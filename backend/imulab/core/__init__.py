"""The numerical core of imulab: numpy, scipy and PyWavelets only.

Nothing here imports the web service, the database or the device layer
(``tests/core/test_purity.py`` proves it), so the core can be installed and
scripted on its own. Frames, units and signs follow the package docstring
(:mod:`imulab`).
"""
