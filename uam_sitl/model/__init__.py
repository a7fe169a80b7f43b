"""The UAM's rigid-body model: parameters, the sympy derivation and its generated kernels, rotors.

``params`` (Table 1 presets), ``derivation`` (sympy Euler-Lagrange, writes ``_generated.py``),
``dynamics`` (``RobotModel``: D, C, G, energy, forward dynamics), ``rotors`` (quad-X actuation).
See docs/MODEL.md.
"""
