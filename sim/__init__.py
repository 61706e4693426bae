"""cotwin.sim: the twin core (physics, controller, planner, FSM, vision, simulated operator).

No web code lives here: nothing in ``sim`` imports ``server``, FastAPI or viser.
Units are SI throughout (m, rad, s, N, N·m, kg). The base frame X_B is the MuJoCo world frame.
"""
