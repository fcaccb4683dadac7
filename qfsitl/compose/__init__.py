"""Composition: a mission becomes blocks — reference, controller, ideal loop, vehicle,
sensors, wind, the vehicle's flight stack and process. The one place where mission fields
become block arguments, used by every app (simulate, vehicle, offboard, run)."""
