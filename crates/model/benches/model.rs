//! Criterion benchmarks of F(X, U), A = ∂F/∂X (with and without F; by dual numbers and by the
//! generated code), B = ∂F/∂U and one RK4 step, at a perturbed hover near the ground.
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use heli_model::{
    derivative, derivative_and_jacobian, generated, input_jacobian, jacobian, rk4_step,
    trim::hover_trim, Controls, Parameters,
};
use nalgebra::Vector3;

fn bench(c: &mut Criterion) {
    let p = Parameters::paper_airframe();
    let (mut x, u) = match hover_trim(&p, Vector3::new(0.0, 0.0, -1.0), 0.3) {
        Ok(t) => (t.state, t.controls),
        Err(_) => (heli_model::State23::default(), Controls::default()),
    };
    x.set_rates(Vector3::new(0.2, -0.1, 0.3));
    x.set_velocity_body(Vector3::new(1.0, 0.5, -0.2));
    let u = Controls {
        delta_lat: 20.0,
        delta_lon: -15.0,
        ..u
    };
    c.bench_function("derivative", |b| {
        b.iter(|| derivative(black_box(&x), black_box(&u), &p, false))
    });
    c.bench_function("jacobian", |b| {
        b.iter(|| jacobian(black_box(&x), black_box(&u), &p, false))
    });
    c.bench_function("derivative_and_jacobian", |b| {
        b.iter(|| derivative_and_jacobian(black_box(&x), black_box(&u), &p, false))
    });
    c.bench_function("generated::derivative_and_jacobian", |b| {
        b.iter(|| generated::derivative_and_jacobian(black_box(&x), black_box(&u), &p, false))
    });
    // In place into a matrix it filled before, as the filter calls it.
    let mut a = heli_model::StateJacobian::zeros();
    c.bench_function("generated::derivative_and_jacobian_into", |b| {
        b.iter(|| {
            generated::derivative_and_jacobian_into(black_box(&x), black_box(&u), &p, false, &mut a)
        })
    });
    c.bench_function("input_jacobian", |b| {
        b.iter(|| input_jacobian(black_box(&x), black_box(&u), &p, false))
    });
    c.bench_function("rk4_step", |b| {
        b.iter(|| rk4_step(black_box(&x), black_box(&u), &p, 0.002, false))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
