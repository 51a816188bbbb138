"""Learning agents that choose the IMPC time parameter t_o."""
