//! Time to turn one 64x64 patch (a sphere of radius 5 cm seen from 0.1 m) into a CMP
//! State: mask, back-projection, normal, curvature fit, colour, noise, filter.

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;

use cmp_messages::geometry::Vec3;
use common::{look_at, object_centre, render, Shape, Surface};
use criterion::{criterion_group, criterion_main, Criterion};
use sensor_module::{SensorModule, SensorModuleConfig};

fn patch_to_state(c: &mut Criterion) {
    let centre = object_centre();
    let eye = centre + Vec3::new(0.0, 0.0, 0.15);
    let image = render(
        &[Shape::new(Surface::Sphere {
            centre,
            radius: 0.05,
        })],
        look_at(eye, centre, Vec3::y()),
    )
    .image;
    for (name, config) in [
        (
            "paper_eval_distant",
            SensorModuleConfig::paper_eval_distant(),
        ),
        ("training_distant", SensorModuleConfig::training_distant()),
    ] {
        let mut sm = SensorModule::new("patch", config, 0).expect("preset validates");
        c.bench_function(&format!("sphere_patch_64x64_to_state/{name}"), |b| {
            b.iter(|| sm.step(black_box(&image), false))
        });
    }
}

criterion_group!(benches, patch_to_state);
criterion_main!(benches);
