"""The simulated vehicle's own flight stack (PX4-like), pure: no sockets, no clocks.

- ``commander``: arming, flight modes, commands, the offboard failsafe (what to do);
- ``navigator``: what AUTO.TAKEOFF / LOITER / RTL fly, and the takeoff, return and
  reposition commands; ``trajectory``: its straight-line, trapezoidal-speed legs;
- ``pilot``: the commander's motion -> rotor commands, with the onboard loops handed in;
- ``parameters``: the parameter table (derived from the vehicle's data file and the
  commander's settings) and the parameter microservice;
- ``missions``: the mission microservice (an empty plan of every type);
- ``streams``: the message-interval scheduler;
- ``stack``: ``OnboardFlightStack``, all of the above for one vehicle.
"""
