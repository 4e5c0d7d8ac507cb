"""`hil tune`: outer-loop gains by the T-sigma method on the clutch actuator linearised with scipy.

1. Operating point: the static balance at a target capacity (position from the clutch characteristic,
   pressure from the plate force over the levers, spool where the valve flow covers the leakage).
2. Linear model: finite-difference Jacobian of spool + cylinder dynamics (states x, x', p, s, v; input
   S_CCV). Stick-slip, hysteresis and the velocity limit are left out: they are not differentiable and
   the dither is there to hide them.
3. The inner pressure PI (empirical gains from tcu_stub/params.toml) closes around it; what the outer
   loop sees is p_set -> s_plate. Its slowest time constant is T1, the sum of the others T_sigma, and
   the modulus optimum gives Kp = T1 / (2 K T_sigma), Ti = T1.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize, signal

from plant.clutch import HydromechanicalClutch
from plant.hydraulics import Orifice
from plant.params import load_params
from tcu_stub.calibration import load_tcu_params

P_RED = 16e5


def operating_point(cl: HydromechanicalClutch, capacity_nm: float, char) -> dict:
    s_plate = char.position(capacity_nm)
    s_p = s_plate / cl.r
    p0 = cl.r * cl.spring.force(s_plate, 0.0) / cl.area
    leak = cl.c_leak * p0

    def net(x):
        cl.valve.spool.x = x
        return cl.valve.flow(P_RED, p0)[0] - leak

    x0 = optimize.brentq(net, -1.0, 1.0)
    return {"s_plate_m": s_plate, "s_piston_m": s_p, "p_pa": p0, "spool": x0}


def actuator_rhs(cl: HydromechanicalClutch):
    """The nonlinear actuator y' = f(y, u) that is linearised: states [spool x, x', p, s, v], input S_CCV."""
    w, z = cl.valve.spool.w, cl.valve.spool.zeta

    def f(y, u):
        x, xd, p, s, v = y
        cl.valve.spool.x = x
        r = cl.rhs(p, s, v, P_RED, 0.0)  # the friction direction at 0: hysteresis left out (above)
        return np.array([xd, w * w * (u - x) - 2 * z * w * xd, r[0], r[1], r[2]])

    return f


def operating_state(op: dict) -> np.ndarray:
    return np.array([op["spool"], 0.0, op["p_pa"], op["s_piston_m"], 0.0])


def actuator(capacity_nm: float = 150.0, params: str = "detailed"):
    """(clutch, operating point, clutch characteristic) of clutch 1 at a target capacity."""
    prm = load_params(params)
    tp = load_tcu_params()
    from tcu_stub.clutch_control import ClutchCharacteristic

    ch = tp["clutch_characteristic"]
    char = ClutchCharacteristic(ch["position_m"], ch["capacity_nm"])
    ori = Orifice(prm["orifice"]["discharge_coefficient"], prm["oil"]["density_kg_m3"], prm["orifice"]["p_critical_pa"])
    cl = HydromechanicalClutch(prm, 1, ori)
    return cl, operating_point(cl, capacity_nm, char), char


def linearise(cl: HydromechanicalClutch, op: dict):
    f = actuator_rhs(cl)
    y0 = operating_state(op)
    u0 = op["spool"]
    n = len(y0)
    scale = np.array([1e-4, 1e-2, 1e2, 1e-7, 1e-5])
    a = np.zeros((n, n))
    for i in range(n):
        d = np.zeros(n)
        d[i] = scale[i]
        a[:, i] = (f(y0 + d, u0) - f(y0 - d, u0)) / (2 * scale[i])
    b = ((f(y0, u0 + 1e-4) - f(y0, u0 - 1e-4)) / 2e-4).reshape(n, 1)
    c = np.array([[0, 0, 1e-5, 0, 0], [0, 0, 0, cl.r, 0]])  # outputs: p in bar, plate position in m
    return a, b, c


def inner_closed_loop(a, b, c, kp: float, ki: float):
    """Augment with the inner PI (state: integral of the pressure error): p_set -> (p, s_plate)."""
    n = a.shape[0]
    cp = c[0:1]
    # u = kp (r - p) + ki q,  q' = r - p
    a_cl = np.block([[a - kp * b @ cp, ki * b], [-cp, np.zeros((1, 1))]])
    b_cl = np.vstack([kp * b, np.ones((1, 1))])
    c_cl = np.hstack([c, np.zeros((2, 1))])
    return a_cl, b_cl, c_cl, n


def t_sigma_gains(a_cl, b_cl, c_cl) -> dict:
    num, den = signal.ss2tf(a_cl, b_cl, c_cl[1:2], np.zeros((1, 1)))
    num = np.trim_zeros(num[0], "f")
    k = num[-1] / den[-1]
    poles = np.roots(den)
    tcs = sorted((-1.0 / p.real for p in poles if p.real < 0), reverse=True)
    zeros = np.roots(num) if len(num) > 1 else np.array([])
    t1 = tcs[0]
    t_sigma = sum(tcs[1:]) - sum(-1.0 / zr.real for zr in zeros if zr.real < 0)
    t_sigma = max(t_sigma, 1e-4)
    kp = t1 / (2 * k * t_sigma)
    return {
        "K_m_per_bar": k,
        "T1_s": t1,
        "T_sigma_s": t_sigma,
        "kp_bar_per_m": kp,
        "ti_s": t1,
        "poles": poles,
        "num": num,
        "den": den,
    }


def margins(num, den, kp: float, ti: float) -> dict:
    w = np.logspace(-1, 5, 20000)
    g = np.polyval(num, 1j * w) / np.polyval(den, 1j * w)
    cpi = kp * (1 + 1 / (1j * w * ti))
    loop = g * cpi
    mag, ph = np.abs(loop), np.unwrap(np.angle(loop))
    i_c = np.flatnonzero(np.diff(np.sign(mag - 1)))
    pm = float(180 + np.degrees(ph[i_c[0]])) if len(i_c) else float("inf")
    i_p = np.flatnonzero(np.diff(np.sign(ph + np.pi)))
    gm = float(-20 * np.log10(mag[i_p[0]])) if len(i_p) else float("inf")
    return {
        "phase_margin_deg": pm,
        "gain_margin_db": gm,
        "crossover_hz": float(w[i_c[0]] / (2 * np.pi)) if len(i_c) else None,
    }


def tune(capacity_nm: float = 150.0, params: str = "detailed") -> dict:
    tp = load_tcu_params()
    cl, op, _char = actuator(capacity_nm, params)
    a, b, c = linearise(cl, op)
    il = tp["inner_loop"]
    a_cl, b_cl, c_cl, _ = inner_closed_loop(a, b, c, il["kp_per_bar"], il["ki_per_bar_s"])
    ts = t_sigma_gains(a_cl, b_cl, c_cl)
    ol = tp["outer_loop"]
    return {
        "operating_point": {"capacity_nm": capacity_nm, **op},
        "open_loop_poles": np.linalg.eigvals(a),
        "inner_closed_loop_poles": ts["poles"],
        "t_sigma": {k: ts[k] for k in ("K_m_per_bar", "T1_s", "T_sigma_s", "kp_bar_per_m", "ti_s")},
        "margins_t_sigma": margins(ts["num"], ts["den"], ts["kp_bar_per_m"], ts["ti_s"]),
        "configured": {"kp_bar_per_m": ol["kp_bar_per_m"], "ti_s": ol["ti_s"]},
        "margins_configured": margins(ts["num"], ts["den"], ol["kp_bar_per_m"], ol["ti_s"]),
        "linear_model": {"A": a, "B": b, "C": c},
    }


def print_tune(res: dict) -> None:
    np.set_printoptions(precision=4, suppress=False, linewidth=120)
    op = res["operating_point"]
    print(
        f"operating point: {op['capacity_nm']:.0f} Nm, plate {op['s_plate_m'] * 1e3:.3f} mm, "
        f"p {op['p_pa'] / 1e5:.2f} bar, spool {op['spool']:.4f}"
    )
    lm = res["linear_model"]
    print("linear model x' = A x + B u, states [spool x, spool x', p (Pa), s (m), v (m/s)], u = S_CCV")
    print("A =\n", lm["A"])
    print("B =", lm["B"].ravel())
    print("open-loop poles [1/s]:", res["open_loop_poles"])
    print("with the inner PI, p_set -> s_plate poles [1/s]:", res["inner_closed_loop_poles"])
    ts = res["t_sigma"]
    print(
        f"T-sigma: K = {ts['K_m_per_bar'] * 1e6:.2f} um/bar, T1 = {ts['T1_s'] * 1e3:.2f} ms, "
        f"T_sigma = {ts['T_sigma_s'] * 1e3:.2f} ms -> Kp = {ts['kp_bar_per_m']:.0f} bar/m, "
        f"Ti = {ts['ti_s'] * 1e3:.1f} ms"
    )
    m = res["margins_t_sigma"]
    print(
        f"  margins with these gains: phase {m['phase_margin_deg']:.1f} deg, gain {m['gain_margin_db']:.1f} dB, "
        f"crossover {m['crossover_hz']} Hz"
    )
    cf, mc = res["configured"], res["margins_configured"]
    print(
        f"configured (tcu_stub/params.toml): Kp = {cf['kp_bar_per_m']:.0f} bar/m, Ti = {cf['ti_s'] * 1e3:.1f} ms: "
        f"phase {mc['phase_margin_deg']:.1f} deg, gain {mc['gain_margin_db']:.1f} dB"
    )
