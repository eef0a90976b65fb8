"""Mock serial devices: a simulated vessel and device emulators behind pseudo-terminals.

They speak the real wire protocols byte for byte, so the drivers and the loop can be rehearsed and tested with
no hardware. ``python -m mock_devices --help`` starts a mock vessel.
"""
