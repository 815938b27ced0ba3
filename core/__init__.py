"""fieldwatch core: field maps, planning, motion, moisture, sensors, missions and storage.

Plain functions on numpy arrays and dataclasses; no ports, terminals or threads.
"""
