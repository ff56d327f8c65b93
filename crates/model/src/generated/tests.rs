//! The generated F and A against the dual-number path, their pattern against what the duals see,
//! and the committed file against the script's output.

use proptest::prelude::*;

use super::*;
use crate::tests::{scaled_controls, scaled_state};

/// |a − b| ≤ TOL·(1 + |b|) for every entry (b the dual-number reference).
const TOL: f64 = 1e-12;

/// The paper's airframe with the parameters that the paper's values leave at zero or diagonal
/// moved (`r` in [−1, 1]): a non-diagonal inertia, a tail rotor above the CG, another CG offset,
/// ground level, trim pedal, rotor inertia and hub spring, so that every parameter term of the
/// generated code is exercised.
/// (`perturbed_params(r, true)` keeps the inertia diagonal, moving its moments instead.)
fn perturbed_params(r: &[f64; 8], diagonal_inertia: bool) -> Parameters {
    let mut p = Parameters::paper_airframe();
    if diagonal_inertia {
        p.inertia[(0, 0)] *= 1.0 + 0.5 * r[0];
        p.inertia[(1, 1)] *= 1.0 + 0.5 * r[1];
    } else {
        p.inertia[(0, 2)] = 0.02 * r[0];
        p.inertia[(2, 0)] = 0.02 * r[0];
        p.inertia[(0, 1)] = 0.01 * r[1];
        p.inertia[(1, 0)] = 0.01 * r[1];
    }
    p.h_tail = 0.1 * r[2];
    p.x_h = 0.019 + 0.02 * r[3];
    p.z_ground = r[4];
    p.delta_peds = 100.0 + 50.0 * r[5];
    p.c_r = 0.01 * (1.0 + 0.5 * r[6]);
    p.k_beta = 54.0 * (1.0 + 0.5 * r[7]);
    p
}

/// Worst |a − b|/(1 + |b|) over F and A (b from the duals).
fn worst_error(x: &State23, u: &Controls, p: &Parameters, on_ground: bool) -> f64 {
    let (f, a) = derivative_and_jacobian(x, u, p, on_ground);
    let (f_ref, a_ref) = crate::derivative_and_jacobian(x, u, p, on_ground);
    let rel = |a: f64, b: f64| (a - b).abs() / (1.0 + b.abs());
    let f_err = f.zip_map(&f_ref, rel).max();
    let a_err = a.zip_map(&a_ref, rel).max();
    f_err.max(a_err)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, .. ProptestConfig::default() })]

    /// Generated F and A equal the duals' to 1e-12 over the envelope (the ground-effect region
    /// z ∈ [−5.1, 0.1] m, quaternion norms 0.8-1.2, both modes), with the paper's parameters and
    /// perturbed ones, with a diagonal inertia and without.
    #[test]
    fn generated_f_and_a_equal_the_dual_numbers(
        r in prop::array::uniform23(-1.0f64..1.0),
        c in prop::array::uniform5(-1.0f64..1.0),
        k in prop::array::uniform8(-1.0f64..1.0),
        on_ground in any::<bool>(),
        kind in 0..3u8,
    ) {
        let p = match kind {
            0 => Parameters::paper_airframe(),
            _ => perturbed_params(&k, kind == 1),
        };
        prop_assert_eq!(p.validate(), Ok(()));
        let err = worst_error(&scaled_state(&r), &scaled_controls(&c), &p, on_ground);
        prop_assert!(err <= TOL, "worst error {err:e}");
    }
}

/// xorshift64*: a reproducible stream in [−1, 1) without proptest's shrinking.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11;
        v as f64 / (1u64 << 52) as f64 - 1.0
    }
    fn array<const M: usize>(&mut self) -> [f64; M] {
        core::array::from_fn(|_| self.next())
    }
}

fn mask(entries: &[(u8, u8)]) -> [[bool; N_STATES]; N_STATES] {
    let mut m = [[false; N_STATES]; N_STATES];
    for &(i, j) in entries {
        m[usize::from(i)][usize::from(j)] = true;
    }
    m
}

#[test]
fn the_symbolic_pattern_is_exactly_what_the_dual_numbers_see() {
    // Every entry the duals find non-zero at 300 random states, controls and parameter sets per
    // mode is in the generated pattern of that mode, and every entry of the pattern is non-zero
    // somewhere: the symbolic structure is neither too small (a missed dependency) nor loose.
    let mut rng = Rng(0x6a09_e667_f3bc_c908);
    for (on_ground, diagonal_inertia, entries) in [
        (false, false, &A_PATTERN_FLIGHT[..]),
        (false, true, &A_PATTERN_FLIGHT_DIAGONAL_INERTIA[..]),
        (true, false, &A_PATTERN_GROUND[..]),
        (true, true, &A_PATTERN_GROUND[..]),
    ] {
        let allowed = mask(entries);
        let mut seen = [[false; N_STATES]; N_STATES];
        for _ in 0..300 {
            let p = perturbed_params(&rng.array(), diagonal_inertia);
            assert_eq!(inertia_is_diagonal(&p), diagonal_inertia);
            assert_eq!(pattern(&p, on_ground), entries);
            let (x, u) = (scaled_state(&rng.array()), scaled_controls(&rng.array()));
            let a = crate::jacobian(&x, &u, &p, on_ground);
            for (i, row) in seen.iter_mut().enumerate() {
                for (j, s) in row.iter_mut().enumerate() {
                    if a[(i, j)] != 0.0 {
                        assert!(
                            allowed[i][j],
                            "on ground {on_ground}: A[{i}][{j}] = {}",
                            a[(i, j)]
                        );
                        *s = true;
                    }
                }
            }
        }
        assert_eq!(
            seen, allowed,
            "on ground {on_ground}, diagonal I {diagonal_inertia}"
        );
    }
    // A_PATTERN is their union (the diagonal inertia's flight pattern is within the general one).
    let (fl, fd) = (
        mask(&A_PATTERN_FLIGHT),
        mask(&A_PATTERN_FLIGHT_DIAGONAL_INERTIA),
    );
    let (gr, all) = (mask(&A_PATTERN_GROUND), mask(&A_PATTERN));
    for i in 0..N_STATES {
        for j in 0..N_STATES {
            assert_eq!(all[i][j], fl[i][j] || gr[i][j], "({i}, {j})");
            assert!(fl[i][j] || !fd[i][j], "({i}, {j})");
        }
    }
}

#[test]
fn only_the_pattern_is_written_and_a_mode_change_clears_the_other_modes_entries() {
    let p = Parameters::paper_airframe();
    let mut rng = Rng(7);
    let (x, u) = (scaled_state(&rng.array()), scaled_controls(&rng.array()));
    let all = mask(&A_PATTERN);
    // Outside the pattern a sentinel survives; inside, every entry is written (the diagonal
    // inertia's cross entries as 0).
    let mut a = StateJacobian::from_element(7.0);
    let _ = derivative_and_jacobian_into(&x, &u, &p, false, &mut a);
    let own = mask(pattern(&p, false));
    for i in 0..N_STATES {
        for j in 0..N_STATES {
            match (all[i][j], own[i][j]) {
                (false, _) => assert_eq!(a[(i, j)], 7.0, "({i}, {j}) written"),
                (true, false) => assert_eq!(a[(i, j)], 0.0, "({i}, {j}) not cleared"),
                (true, true) => assert_ne!(a[(i, j)], 7.0, "({i}, {j}) not written"),
            }
        }
    }
    // In place, flight → ground → flight, with a non-diagonal inertia and a diagonal one, gives
    // each fresh A exactly.
    let mut a = StateJacobian::zeros();
    let q = perturbed_params(&rng.array(), false);
    for (on_ground, p) in [
        (false, &q),
        (true, &q),
        (false, &p),
        (false, &q),
        (false, &p),
    ] {
        let f = derivative_and_jacobian_into(&x, &u, p, on_ground, &mut a);
        assert_eq!((f, a), derivative_and_jacobian(&x, &u, p, on_ground));
    }
}

#[test]
fn generated_f_and_a_equal_the_dual_numbers_beyond_the_envelope_and_at_rest() {
    // Three times the envelope (z to −10 m, 24 m/s, 6 rad/s, quaternion norms 0.4-1.6), and the
    // default state (level, at rest, on the ground level), both modes.
    let mut rng = Rng(0xbb67_ae85_84ca_a73b);
    let p = Parameters::paper_airframe();
    let mut worst = 0.0f64;
    for k in 0..400 {
        let r: [f64; N_STATES] = rng.array();
        let c: [f64; 5] = rng.array();
        let x = scaled_state(&r.map(|v| 3.0 * v));
        let u = scaled_controls(&c.map(|v| 3.0 * v));
        worst = worst.max(worst_error(&x, &u, &p, k % 2 == 0));
    }
    for on_ground in [false, true] {
        worst = worst.max(worst_error(
            &State23::default(),
            &Controls::default(),
            &p,
            on_ground,
        ));
    }
    println!("worst |generated − dual|/(1 + |dual|): {worst:e}");
    assert!(worst <= TOL, "worst error {worst:e}");
}

#[test]
fn the_committed_file_is_what_the_script_writes() {
    // Runs `codegen/jacobian.py --check` where python3 has the sympy version the committed file
    // was generated with (its header names it; another version may order the subexpressions
    // differently); says so and passes elsewhere — the tests above still hold the file to the
    // duals.
    let dir = env!("CARGO_MANIFEST_DIR");
    let committed = include_str!("jacobian.rs");
    let wanted = committed
        .lines()
        .next()
        .and_then(|l| l.split("with sympy ").nth(1))
        .and_then(|v| v.split(':').next())
        .unwrap_or("");
    assert!(!wanted.is_empty(), "the header names no sympy version");
    let version = std::process::Command::new("python3")
        .args(["-c", "import sympy; print(sympy.__version__)"])
        .output();
    match version {
        Ok(out)
            if out.status.success() && String::from_utf8_lossy(&out.stdout).trim() == wanted =>
        {
            let check = std::process::Command::new("python3")
                .arg(format!("{dir}/codegen/jacobian.py"))
                .arg("--check")
                .output()
                .expect("python3 ran a moment ago");
            assert!(
                check.status.success(),
                "the committed generated/jacobian.rs is not what codegen/jacobian.py writes: {}",
                String::from_utf8_lossy(&check.stderr)
            );
        }
        _ => eprintln!("skipped: python3 with sympy {wanted} not found"),
    }
}
