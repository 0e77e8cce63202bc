"""The object-level semantic PF of the AUV work (Maurelli et al. 2019) and its geometric baseline.

``world`` builds the arena (an object catalog of circles and segments), ``detector`` the simulated object
detector (class, range, bearing), ``raycast`` the range scanner, ``sensors`` both likelihoods, and
``sim`` the Monte Carlo comparison: ``run_monte_carlo(AuvSimConfig(...)).summary()``, or one run with
``simulate_run(build_world(cfg), cfg, "semantic", run)``. ``swapf auv-sim`` is its command line.
"""
