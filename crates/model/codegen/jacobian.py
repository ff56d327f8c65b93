#!/usr/bin/env python3
"""Generates crates/model/src/generated/jacobian.rs: F(X, U) and A = ∂F/∂X of the helicopter model
(Bristeau et al. 2010, §4-5), derived symbolically with sympy and written as straight-line Rust
with common subexpressions eliminated (sympy.cse), the way PX4's EKF2 commits its SymForce output.

The equations below are those of crates/model/src/terms.rs as assembled by model.rs, term by term
(each function names the terms.rs function it restates). The generated file is tested against the
dual-number path of those files to 1e-12 (crates/model/src/generated/tests.rs) and against this
script's output (`--check`, run by `generated::tests::the_committed_file_is_what_the_script_writes`
when python3 with sympy is present).

Re-run (from the repository root):  python3 crates/model/codegen/jacobian.py
Check without writing:              python3 crates/model/codegen/jacobian.py --check
Needs sympy (`pip install sympy`); the output depends on the sympy version (its header names it).
"""

import sys
from pathlib import Path

import sympy as sp

OUT = Path(__file__).resolve().parent.parent / "src" / "generated" / "jacobian.rs"
N = 23

# The 23 states, in crates/model/src/state.rs order, as Rust identifiers of the generated code.
STATE_NAMES = [
    "pos_x", "pos_y", "pos_z",
    "vel_u", "vel_v", "vel_w",
    "q0", "q1", "q2", "q3",
    "rate_p", "rate_q", "rate_r",
    "flap_a", "flap_b", "bell_c", "bell_d",
    "fu_x", "fu_y", "fu_z",
    "gu_x", "gu_y", "gu_z",
]
X = sp.symbols(STATE_NAMES, real=True)
(pos_x, pos_y, pos_z, vel_u, vel_v, vel_w, q0, q1, q2, q3, rate_p, rate_q, rate_r,
 flap_a, flap_b, bell_c, bell_d, fu_x, fu_y, fu_z, gu_x, gu_y, gu_z) = X

# Controls (crates/model/src/controls.rs order; the throttle is not used by F).
delta_lat, delta_lon, delta_col, delta_ped = sp.symbols(
    "delta_lat delta_lon delta_col delta_ped", real=True)

# Parameters: every one an f64 input of the generated function, read from `Parameters` (or
# precomputed from it) by the hand-written generated/mod.rs (`Constants`).
PARAMS = [
    "g", "mass", "h", "x_h", "omega", "c_r", "k_beta", "tau_f", "flap_coupling", "tau_s",
    "a_lon", "b_lat", "c_lon", "d_lat", "k_c", "k_d", "z_col", "col_s", "col_ge", "z_ge",
    "z_ground", "y_ped", "l_ped", "h_tail", "main_rotor_torque_z", "tau_force", "tau_torque",
    "tau_ground",
]
K = {n: sp.Symbol(n, real=True) for n in PARAMS}
INERTIA = sp.Matrix(3, 3, lambda i, j: sp.Symbol(f"inertia_{i}{j}", real=True))
INERTIA_INV = sp.Matrix(3, 3, lambda i, j: sp.Symbol(f"inertia_inv_{i}{j}", real=True))


def cross(u, v):
    """terms::cross."""
    return [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]]


def add(u, v):
    """terms::add."""
    return [u[i] + v[i] for i in range(3)]


def mat_vec(m, v):
    """terms::mat_vec."""
    return [v[0] * m[i, 0] + v[1] * m[i, 1] + v[2] * m[i, 2] for i in range(3)]


def rotation_body_to_ned(q):
    """terms::rotation_body_to_ned: R of q/|q|, R = I + 2/|q|²·(q0[q⃗]ₓ + [q⃗]ₓ²)."""
    a, b, c, d = q
    n2 = a * a + b * b + c * c + d * d
    s = 2 / n2
    return [
        [1 - s * (c * c + d * d), s * (b * c - a * d), s * (b * d + a * c)],
        [s * (b * c + a * d), 1 - s * (b * b + d * d), s * (c * d - a * b)],
        [s * (b * d - a * c), s * (c * d + a * b), 1 - s * (b * b + c * c)],
    ]


def position_rate(r, v):
    """terms::position_rate, Eq. 1: Ẋ = R V."""
    return [r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2] for i in range(3)]


def velocity_rate(omega, v, f, m):
    """terms::velocity_rate, Eq. 1: V̇ = −Ω × V + F/m."""
    w_x_v = cross(omega, v)
    return [f[i] / m - w_x_v[i] for i in range(3)]


def quaternion_rate(q, omega):
    """terms::quaternion_rate: q̇ = ½ q ⊗ (0, Ω)."""
    a, b, c, d = q
    p, qq, r = omega
    half = sp.Rational(1, 2)
    return [
        (-(b * p) - c * qq - d * r) * half,
        (a * p + c * r - d * qq) * half,
        (a * qq - b * r + d * p) * half,
        (a * r + b * qq - c * p) * half,
    ]


def diagonal(m):
    """m with its off-diagonal entries 0."""
    return sp.Matrix(3, 3, lambda i, j: m[i, j] if i == j else 0)


def rate_rate(omega, gamma_total, diagonal_inertia):
    """terms::rate_rate, Eq. 1: Ω̇ = I⁻¹(−Ω × IΩ + Γ). With `diagonal_inertia` the off-diagonal
    entries of I and I⁻¹ are 0 (the inverse of a diagonal I is diagonal)."""
    i, i_inv = INERTIA, INERTIA_INV
    if diagonal_inertia:
        i, i_inv = diagonal(i), diagonal(i_inv)
    w_x_iw = cross(omega, mat_vec(i, omega))
    return mat_vec(i_inv, [gamma_total[k] - w_x_iw[k] for k in range(3)])


def gravity_body(r):
    """terms::gravity_body: m Rᵀ[0, 0, g]."""
    mg = K["mass"] * K["g"]
    return [r[2][0] * mg, r[2][1] * mg, r[2][2] * mg]


def bell_mixer(d_lat, d_lon, c, d):
    """terms::bell_mixer, Eq. 4."""
    return d_lat + d * K["k_d"], d_lon + c * K["k_c"]


def flapping_rates(a, b, p_rate, q_rate, lat_aug, lon_aug):
    """terms::flapping_rates, Eq. 2."""
    tau_f, ab = K["tau_f"], K["flap_coupling"]
    a_dot = (-(q_rate * tau_f) + b * ab + lon_aug * K["a_lon"] - a) / tau_f
    b_dot = (-(p_rate * tau_f) - a * ab + lat_aug * K["b_lat"] - b) / tau_f
    return a_dot, b_dot


def bell_bar_rates(c, d, p_rate, q_rate, d_lat, d_lon):
    """terms::bell_bar_rates, Eq. 3."""
    tau_s = K["tau_s"]
    c_dot = (-(q_rate * tau_s) + d_lon * K["c_lon"] - c) / tau_s
    d_dot = (-(p_rate * tau_s) + d_lat * K["d_lat"] - d) / tau_s
    return c_dot, d_dot


def thrust(d_col, z):
    """terms::thrust with terms::ground_effect, Eqs. 7, 8, 10."""
    ground_effect = sp.exp((z - K["z_ground"]) / K["z_ge"]) * K["col_ge"]
    return ((d_col - K["col_s"] + ground_effect) * K["z_col"] + K["g"]) * K["mass"]


def flight_wrench(rot):
    """model::flight_wrench: (force, torque) in body axes about the CG."""
    t = thrust(delta_col, pos_z)
    r_aero = [-(t * flap_a), t * flap_b, -t]  # terms::rotor_force
    f_tail = [0, delta_ped * (K["mass"] * K["y_ped"]), 0]  # terms::tail_force
    force = add(add(r_aero, f_tail), add(gravity_body(rot), [fu_x, fu_y, fu_z]))
    m_aero = cross([K["x_h"], 0, -K["h"]], r_aero)  # terms::rotor_moment
    m_beta = [flap_b * K["k_beta"], flap_a * K["k_beta"], 0]  # terms::hub_spring_moment
    k = K["omega"] * K["c_r"]
    m_gyro = [rate_q * k, -(rate_p * k), 0]  # terms::gyro_moment
    m_tail = cross([-K["l_ped"], 0, -K["h_tail"]], f_tail)  # terms::tail_moment
    q_mr = [0, 0, K["main_rotor_torque_z"]]  # terms::main_rotor_torque
    torque = add(add(add(m_aero, m_beta), add(m_gyro, m_tail)), add(q_mr, [gu_x, gu_y, gu_z]))
    return force, torque


def derivative(on_ground, diagonal_inertia=False):
    """model::derivative_generic: F(X, U), the 23 state derivatives."""
    q = [q0, q1, q2, q3]
    vel = [vel_u, vel_v, vel_w]
    omega = [rate_p, rate_q, rate_r]
    rot = rotation_body_to_ned(q)
    x_dot = position_rate(rot, vel)
    q_dot = quaternion_rate(q, omega)
    if on_ground:
        v_dot = [-c / K["tau_ground"] for c in vel]  # terms::ground_constraint_rate
        w_dot = [-c / K["tau_ground"] for c in omega]
        d_lat, d_lon = 0, 0
    else:
        force, torque = flight_wrench(rot)
        v_dot = velocity_rate(omega, vel, force, K["mass"])
        w_dot = rate_rate(omega, torque, diagonal_inertia)
        d_lat, d_lon = delta_lat, delta_lon
    lat_aug, lon_aug = bell_mixer(d_lat, d_lon, bell_c, bell_d)
    a_dot, b_dot = flapping_rates(flap_a, flap_b, rate_p, rate_q, lat_aug, lon_aug)
    c_dot, d_dot = bell_bar_rates(bell_c, bell_d, rate_p, rate_q, d_lat, d_lon)
    unknown = [-s / K["tau_force"] for s in (fu_x, fu_y, fu_z)]  # terms::gauss_markov_rate
    unknown += [-s / K["tau_torque"] for s in (gu_x, gu_y, gu_z)]
    return x_dot + v_dot + q_dot + w_dot + [a_dot, b_dot, c_dot, d_dot] + unknown


def pattern(jac):
    """Structurally non-zero entries (i, j) of a symbolic Jacobian, in column-major order."""
    return [(i, j) for j in range(N) for i in range(N) if jac[i, j] != 0]


class Printer:
    """Rust f64 expressions of sympy ones. Written here rather than sympy's RustCodePrinter, which
    in sympy 1.14 drops the parentheses of a sum inside a product (it prints a*(b + c) as
    `a*b + c`). Sums inside products and quotients are parenthesised; integer powers are written
    as products (no powi calls); literals are f64."""

    def doprint(self, e):
        return self.expr(e)

    def expr(self, e):
        if e.is_Symbol:
            return e.name
        if e.is_Integer:
            return f"{int(e)}.0_f64"
        if e.is_Rational:
            return f"({int(e.p)}.0_f64 / {int(e.q)}.0)"
        if e.is_Float:
            return f"{float(e)!r}_f64"
        if e.is_Add:
            return self.add(e)
        if e.is_Mul or e.is_Pow:
            return self.mul(e)
        if isinstance(e, sp.exp):
            return f"({self.expr(e.args[0])}).exp()"
        raise ValueError(f"cannot print {e!r}")

    def add(self, e):
        out = ""
        for k, term in enumerate(e.as_ordered_terms()):
            coeff = term.as_coeff_Mul()[0]
            negative = coeff.is_Number and coeff < 0
            text = self.expr(-term) if negative else self.expr(term)
            if k == 0:
                out = f"-{text}" if negative else text
            else:
                out += f" - {text}" if negative else f" + {text}"
        return out

    def factor(self, e):
        """A factor of a product: sums parenthesised."""
        text = self.expr(e)
        return f"({text})" if e.is_Add or (e.is_Number and e < 0) else text

    def mul(self, e):
        coeff, rest = e.as_coeff_Mul()
        factors = sp.Mul.make_args(rest)
        num, den = [], []
        for f in factors:
            if f.is_Pow and f.exp.is_Integer and f.exp < 0:
                den.append(f.base if f.exp == -1 else sp.Pow(f.base, -f.exp, evaluate=False))
            else:
                num.append(f)
        parts = []
        for f in num:
            if f.is_Pow:
                if not (f.exp.is_Integer and 2 <= f.exp <= 3):
                    raise ValueError(f"cannot print power {f!r}")
                parts.append("(" + "*".join([self.factor(f.base)] * int(f.exp)) + ")")
            else:
                parts.append(self.factor(f))
        sign = ""
        if coeff < 0:
            sign, coeff = "-", -coeff
        if coeff != 1:
            parts.insert(0, self.factor(coeff))
        if len(num) == 1 and num[0].is_Pow and not den and coeff == 1 and not sign:
            parts[0] = parts[0][1:-1]  # a lone power: x*x, not (x*x)
        text = "*".join(parts) if parts else "1.0_f64"
        for d in den:
            if d.is_Pow:
                text += "/(" + "*".join([self.factor(d.base)] * int(d.exp)) + ")"
            else:
                text += f"/{self.factor(d)}"
        return sign + text


def emit_mode(name, on_ground, diagonal_inertia, union, pr):
    """One mode's function: F and the entries of `union` (A's pattern over the variants)."""
    f = sp.Matrix(derivative(on_ground, diagonal_inertia))
    jac = f.jacobian(sp.Matrix(X))
    own = set(pattern(jac))
    entries = [(i, j) for (i, j) in union if (i, j) in own]
    outputs = list(f) + [jac[i, j] for (i, j) in entries]
    subs, reduced = sp.cse(outputs, symbols=sp.numbered_symbols("t"), optimizations="basic")
    lines = []
    for sym, e in subs:
        lines.append(f"    let {sym} = {pr.doprint(e)};")
    for i in range(N):
        lines.append(f"    f[{i}] = {pr.doprint(reduced[i])};")
    for k, (i, j) in enumerate(entries):
        lines.append(f"    jac[{j}][{i}] = {pr.doprint(reduced[N + k])};")
    zeros = [(i, j) for (i, j) in union if (i, j) not in own]
    for (i, j) in zeros:
        lines.append(f"    jac[{j}][{i}] = 0.0;")
    ops = sum(sp.count_ops(e) for _, e in subs) + sum(sp.count_ops(e) for e in reduced)
    mode = "on the ground" if on_ground else "in flight"
    if diagonal_inertia:
        mode += " with a diagonal inertia"
    header = [
        f"/// F and A {mode}: writes F's 23 entries and A's {len(entries)} structurally",
        f"/// non-zero entries {mode} ({len(zeros)} more of [`A_PATTERN`] set to 0; the rest of",
        "/// `jac` untouched). Column-major: `jac[j][i]` = ∂F_i/∂x_j.",
        f"/// {len(subs)} common subexpressions, {ops} operations (sympy count_ops).",
        "#[inline(always)]",
        "#[allow(unused_variables, clippy::all)]",
        f"pub(super) fn {name}(x: &[f64; 23], u: &[f64; 4], k: &Constants, "
        "f: &mut [f64; 23], jac: &mut [[f64; 23]; 23]) {",
    ]
    unpack = [
        "    let [" + ", ".join(STATE_NAMES) + "] = *x;",
        "    let [delta_lat, delta_lon, delta_col, delta_ped] = *u;",
        "    let Constants { " + ", ".join(PARAMS) + ", inertia, inertia_inv, .. } = *k;",
    ]
    for m, nm in ((INERTIA, "inertia"), (INERTIA_INV, "inertia_inv")):
        cells = ", ".join(f"[{', '.join(str(m[i, j]) for j in range(3))}]" for i in range(3))
        unpack.append(f"    let [{cells}] = {nm};")
    return header + unpack + lines + ["}"], own


def generate():
    pr = Printer()
    structure = lambda *mode: set(pattern(sp.Matrix(derivative(*mode)).jacobian(sp.Matrix(X))))
    flight, flight_diagonal, ground = structure(False), structure(False, True), structure(True)
    union = sorted(flight | flight_diagonal | ground, key=lambda e: (e[1], e[0]))
    body_flight, _ = emit_mode("flight", False, False, union, pr)
    body_flight_diagonal, _ = emit_mode("flight_diagonal_inertia", False, True, union, pr)
    body_ground, _ = emit_mode("ground", True, False, union, pr)

    def pattern_const(name, entries, doc):
        rows = ", ".join(f"({i}, {j})" for (i, j) in entries)
        return [f"/// {doc}", f"pub const {name}: [(u8, u8); {len(entries)}] = [{rows}];"]

    by_col = lambda s: sorted(s, key=lambda e: (e[1], e[0]))
    out = [
        "// @generated by crates/model/codegen/jacobian.py with sympy "
        f"{sp.__version__}: do not edit.",
        "// Re-run: python3 crates/model/codegen/jacobian.py (check: --check).",
        "//! F(X, U) and A = ∂F/∂X of the helicopter model, derived symbolically from the",
        "//! equations of `terms.rs`/`model.rs` (restated in `codegen/jacobian.py`), common",
        "//! subexpressions eliminated. Tested against the dual-number path to 1e-12.",
        "",
        "use super::Constants;",
        "",
    ]
    out += pattern_const(
        "A_PATTERN", union,
        f"(row, column) of A's structurally non-zero entries in any mode, column-major "
        f"({len(union)}): the only entries the generated functions write.")
    out += pattern_const(
        "A_PATTERN_FLIGHT", by_col(flight),
        f"A's structurally non-zero entries in flight ({len(flight)}), column-major.")
    out += pattern_const(
        "A_PATTERN_FLIGHT_DIAGONAL_INERTIA", by_col(flight_diagonal),
        f"A's structurally non-zero entries in flight with a diagonal inertia "
        f"({len(flight_diagonal)}), column-major.")
    out += pattern_const(
        "A_PATTERN_GROUND", by_col(ground),
        f"A's structurally non-zero entries on the ground ({len(ground)}), column-major.")
    out += [""] + body_flight + [""] + body_flight_diagonal + [""] + body_ground
    return "\n".join(out) + "\n"


def main():
    text = generate()
    if "--check" in sys.argv[1:]:
        if OUT.read_text() != text:
            print(f"{OUT} differs from what the script writes", file=sys.stderr)
            sys.exit(1)
        print(f"{OUT} is up to date")
        return
    OUT.write_text(text)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
