"""Pure planning math for planar hyper-redundant manipulators.

Backbone-curve kinematics (paper §2), full and partial shape modification (§3.3, §3.4),
the variable-geometry-truss mechanism, sensors and the world model. numpy/scipy only:
no I/O, threads, clocks or sockets.

Conventions (see docs/CONVENTIONS.md): SI units (m, rad); planar frame with x1 lateral
(``x``) and x2 forward from the base (``y``); θ(s) measured clockwise from the x2 axis;
arc length s in [0, L] metres; mode functions take the normalised arc length σ = s / L.
"""
