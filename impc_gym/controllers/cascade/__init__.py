"""The paper's three-MPC cascade (standard MPC and IMPC): its settings, its problems, its inner loop,
the identification of that loop's response, the controller, and the same problems solved by IPOPT."""
