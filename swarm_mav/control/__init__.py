"""Pure numpy control core: no I/O, no clocks, no globals.

The discrete tick (coordinator, replay), all arrays (N, n), vehicles 0-based::

    out   = controller.control_outputs(state, t, p, v_hat, law)   # -> Outputs(u, theta, theta_dot, ...)
    state = controller.advance(state, out, dt, law)               # exponential Euler of phi, vd_hat
    bank  = observers.kalman_step(bank, z, t_s, mask, u_held, q_var, r_var)   # or KalmanBank.step

Modules: graph, formation, reference, controller, observers, certificate.
"""
