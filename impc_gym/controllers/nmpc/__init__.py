"""The full-state NMPC and its IMPC: its settings, its problem, the real-time-iteration controller,
and the same problem solved by IPOPT."""
