"""Writes the tabulated lift and drag of aerosonde.xml from the coefficients of Beard and McLain,
*Small Unmanned Aircraft: Theory and Practice* (Princeton, 2012), Appendix E and section 4.4.

    CL(alpha) = (1 - sigma) (CL0 + CL_alpha alpha) + sigma 2 sign(alpha) sin^2(alpha) cos(alpha)
    sigma(alpha) = (1 + e^(-M (alpha - alpha0)) + e^(M (alpha + alpha0)))
                   / ((1 + e^(-M (alpha - alpha0))) (1 + e^(M (alpha + alpha0))))
    CD(alpha) = CD_p + (CL0 + CL_alpha alpha)^2 / (pi e AR)

Run `python aircraft/models/aerosonde/make_tables.py` to print the two <tableData> blocks.
"""

import math

CL0, CL_ALPHA, M, ALPHA0 = 0.28, 3.45, 50.0, 0.4712
CD_P, E = 0.0437, 0.9
B, S = 2.8956, 0.55
AR = B * B / S

# 1 deg steps through the flown range and the stall, coarser beyond it
ALPHAS_DEG = list(range(-90, -30, 10)) + list(range(-30, 41)) + list(range(50, 91, 10))


def sigma(a: float) -> float:
    e1 = math.exp(-M * (a - ALPHA0))
    e2 = math.exp(M * (a + ALPHA0))
    return (1.0 + e1 + e2) / ((1.0 + e1) * (1.0 + e2))


def cl(a: float) -> float:
    s = sigma(a)
    flat = 2.0 * math.copysign(1.0, a) * math.sin(a) ** 2 * math.cos(a)
    return (1.0 - s) * (CL0 + CL_ALPHA * a) + s * flat


def cd(a: float) -> float:
    return CD_P + (CL0 + CL_ALPHA * a) ** 2 / (math.pi * E * AR)


if __name__ == "__main__":
    for name, f in (("CL", cl), ("CD", cd)):
        print(f"<!-- {name}(alpha) -->")
        for d in ALPHAS_DEG:
            a = math.radians(d)
            print(f"  {a: .5f}  {f(a): .5f}")


# --- thrust: an APC 18x8E driven by a 2207 W electric motor -------------------------------------
# The propeller's thrust and power coefficients against the advance ratio J = V / (n D) are APC's
# PER3 measurements (at 10000 RPM) as JSBSim ships them in engine/APC_18x8E.xml; the motor's
# power is the Zenoah G-26A class's 2207.27 W (engine/Zenoah_G-26A.xml). At power fraction d and
# airspeed V the propeller turns where d P = C_P(J) rho n^3 D^5, and gives T = C_T(J) rho n^2 D^4.

P_MAX_W = 2207.27
D_M = 18 * 0.0254
RHO = 1.225  # sea level (the table's thrust is not corrected for density)
N_PER_LBF = 4.4482216152605
THRUST_V_MPS = [0, 5, 10, 15, 18, 20, 22, 25, 28, 30, 35, 40, 45, 50]
THRUST_THROTTLE = [0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0]


def apc_tables():
    """(J, C_T) and (J, C_P) rows of JSBSim's engine/APC_18x8E.xml."""
    import os
    import re

    import jsbsim

    text = open(os.path.join(jsbsim.get_default_root_dir(), "engine", "APC_18x8E.xml")).read()

    def rows(name):
        block = re.search(rf'<table name="{name}".*?<tableData>(.*?)</tableData>', text, re.S)
        return [tuple(map(float, ln.split())) for ln in block.group(1).strip().splitlines()]

    return rows("C_THRUST"), rows("C_POWER")


def _interp(rows, x):
    xs = [r[0] for r in rows]
    if x <= xs[0]:
        return rows[0][1]
    if x >= xs[-1]:
        return rows[-1][1]
    for (x0, y0), (x1, y1) in zip(rows, rows[1:], strict=False):
        if x0 <= x <= x1:
            return y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    raise ValueError(x)


def thrust_n(v_mps: float, d: float, ct=None, cp=None) -> float:
    """Thrust at airspeed v and power fraction d (bisection on the propeller speed)."""
    if ct is None:
        ct, cp = apc_tables()
    if d <= 0.0:
        return 0.0
    lo, hi = 1.0, 1000.0  # rev/s
    for _ in range(100):
        n = 0.5 * (lo + hi)
        j = v_mps / (n * D_M)
        p = _interp(cp, j) * RHO * n**3 * D_M**5
        lo, hi = (n, hi) if p < d * P_MAX_W else (lo, n)
    n = 0.5 * (lo + hi)
    j = v_mps / (n * D_M)
    return max(0.0, _interp(ct, j) * RHO * n**2 * D_M**4)


def thrust_table_lbf() -> str:
    ct, cp = apc_tables()
    head = "        " + "".join(f"{d:9.2f}" for d in THRUST_THROTTLE)
    lines = [head]
    for v in THRUST_V_MPS:
        vals = "".join(f"{thrust_n(v, d, ct, cp) / N_PER_LBF:9.3f}" for d in THRUST_THROTTLE)
        lines.append(f"  {v / 0.3048:6.2f}{vals}")
    return "\n".join(lines)
