"""Controllers of the paper: Cartesian impedance, wrench estimation, the contact-adaptive law."""
