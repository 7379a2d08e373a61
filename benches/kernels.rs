//! Criterion benches of the pure-Rust kernels on synthetic inputs shaped like
//! the workloads of `docs/performance.md` (section 3.3).
//!
//! The inputs are generated here with a tiny deterministic LCG (no `rand`), so
//! they are *like* the reference workloads, not bit-identical to them; the
//! side-by-side comparison with the numpy references on the exact workloads
//! is `benches/bench_kernels.py`.
//!
//! Run: `cargo bench --bench kernels` (about a minute). Each kernel is timed
//! with 1 and 2 threads (`fnp::par::set_num_threads`).

use std::f64::consts::PI;
use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use fnp::Proj;
use fnp::project::Projection;
use ndarray::Array2;

/// nuScenes car anchor (l, w, h).
const CAR: [f32; 3] = [4.63, 1.97, 1.74];

/// 64-bit LCG (Knuth's MMIX constants); the top 24 bits give a uniform f32.
struct Lcg(u64);

impl Lcg {
    fn next_f64(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 40) as f64 / (1u64 << 24) as f64
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// Approximately N(0, 1) (Irwin-Hall with 12 terms).
    fn normal(&mut self) -> f64 {
        (0..12).map(|_| self.next_f64()).sum::<f64>() - 6.0
    }
}

fn arr(rows: Vec<[f32; 7]>) -> Array2<f32> {
    let n = rows.len();
    Array2::from_shape_vec((n, 7), rows.into_iter().flatten().collect()).unwrap()
}

fn arr3(rows: Vec<[f32; 3]>) -> Array2<f32> {
    let n = rows.len();
    Array2::from_shape_vec((n, 3), rows.into_iter().flatten().collect()).unwrap()
}

fn arr4(rows: Vec<[f32; 4]>) -> Array2<f32> {
    let n = rows.len();
    Array2::from_shape_vec((n, 4), rows.into_iter().flatten().collect()).unwrap()
}

/// "frustum": 8,192 points in a 10 x 10 x 4 m region, 600 car candidates
/// (10 centres x 5 scales x 12 headings) inside it.
fn pib_frustum() -> (Array2<f32>, Array2<f32>) {
    let mut r = Lcg(1);
    let pts = (0..8192)
        .map(|_| {
            [
                r.uniform(15.0, 25.0) as f32,
                r.uniform(-5.0, 5.0) as f32,
                r.uniform(-1.84, 2.16) as f32,
            ]
        })
        .collect();
    let mut boxes = Vec::with_capacity(600);
    for i in 0..10 {
        let t = i as f64 / 9.0;
        let (cx, cy) = (17.0 + 6.0 * t, -1.0 + 2.0 * t);
        for si in 0..5 {
            let s = 0.957 + (1.2 - 0.957) * si as f64 / 4.0;
            for hi in 0..12 {
                let h = PI * hi as f64 / 12.0;
                boxes.push([
                    cx as f32,
                    cy as f32,
                    -1.0,
                    CAR[0] * s as f32,
                    CAR[1] * s as f32,
                    CAR[2] * s as f32,
                    h as f32,
                ]);
            }
        }
    }
    (arr3(pts), arr(boxes))
}

/// "cloud": a 300k-point sweep-like cloud (density falling with range,
/// ground plus clutter) x 40 car-sized objects at 6-50 m.
fn pib_cloud() -> (Array2<f32>, Array2<f32>) {
    let mut r = Lcg(7);
    let pts = (0..300_000)
        .map(|_| {
            // range ~ exponential-ish: more points near the sensor
            let rng = 2.0 + 68.0 * r.next_f64().powi(2);
            let az = r.uniform(-PI, PI);
            let z = if r.next_f64() < 0.6 {
                -1.84 + 0.02 * r.normal()
            } else {
                r.uniform(-1.84, 2.0)
            };
            [(rng * az.cos()) as f32, (rng * az.sin()) as f32, z as f32]
        })
        .collect();
    let boxes = (0..40)
        .map(|_| {
            let rng = r.uniform(6.0, 50.0);
            let az = r.uniform(-PI, PI);
            let s = r.uniform(0.85, 1.15) as f32;
            [
                (rng * az.cos()) as f32,
                (rng * az.sin()) as f32,
                -1.84 + CAR[2] * s / 2.0,
                CAR[0] * s,
                CAR[1] * s,
                CAR[2] * s,
                r.uniform(-PI, PI) as f32,
            ]
        })
        .collect();
    (arr3(pts), arr(boxes))
}

/// 500 boxes, centres U(-ext/2, ext/2)^2 ("dense": 8 m, "scene": 100 m).
fn bev_boxes(ext: f64, seed: u64) -> Array2<f32> {
    let mut r = Lcg(seed);
    let rows = (0..500)
        .map(|_| {
            [
                r.uniform(-ext / 2.0, ext / 2.0) as f32,
                r.uniform(-ext / 2.0, ext / 2.0) as f32,
                r.uniform(-1.2, -0.6) as f32,
                CAR[0] * r.uniform(0.6, 1.4) as f32,
                CAR[1] * r.uniform(0.6, 1.4) as f32,
                CAR[2] * r.uniform(0.6, 1.4) as f32,
                r.uniform(-PI, PI) as f32,
            ]
        })
        .collect();
    arr(rows)
}

/// nuScenes CAM_FRONT: f = 1266.4, c = (800, 450), 1600 x 900, yaw 0,
/// centre 0.5 m forward and 0.3 m below the LiDAR.
fn cam_front() -> (Proj, f64, f64) {
    let (f, cu, cv) = (1266.4, 800.0, 450.0);
    // lidar -> camera: x_c = -y, y_c = -z, z_c = x
    let r = nalgebra::Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
    let k = nalgebra::Matrix3::new(f, 0.0, cu, 0.0, f, cv, 0.0, 0.0, 1.0);
    let c = nalgebra::Vector3::new(0.5, 0.0, -0.3);
    let t = -(r * c);
    let rt =
        nalgebra::Matrix3x4::from_columns(&[r.column(0).into(), r.column(1).into(), r.column(2).into(), t]);
    (k * rt, 1600.0, 900.0)
}

/// 10^5 car boxes in front of CAM_FRONT, each with a target rectangle equal
/// to its own projected rectangle plus ~N(0, 10 px) per edge.
fn proj_inputs(p: &Proj, w: f64, h: f64) -> (Array2<f32>, Array2<f32>) {
    let mut r = Lcg(3);
    let boxes = arr((0..100_000)
        .map(|_| {
            let rng = r.uniform(5.0, 50.0);
            let az = r.uniform(-0.5, 0.5);
            let dz = CAR[2] * r.uniform(0.9, 1.1) as f32;
            [
                (rng * az.cos()) as f32,
                (rng * az.sin()) as f32,
                -1.84 + dz / 2.0,
                CAR[0] * r.uniform(0.9, 1.1) as f32,
                CAR[1] * r.uniform(0.9, 1.1) as f32,
                dz,
                r.uniform(0.0, PI) as f32,
            ]
        })
        .collect());
    let (rects, _) = fnp::project::project_boxes(boxes.view(), p, w, h, Projection::Clamp);
    let tgt = arr4(
        rects
            .chunks(4)
            .map(|q| std::array::from_fn(|k| q[k] + (10.0 * r.normal()) as f32))
            .collect(),
    );
    (boxes, tgt)
}

/// 13 detection-sized rectangles (about 137 x 137 px) in a 1600 x 900 image.
fn crop_boxes() -> Array2<f32> {
    let mut r = Lcg(11);
    arr4(
        (0..13)
            .map(|_| {
                let (w, h) = (r.uniform(60.0, 250.0), r.uniform(60.0, 250.0));
                let (x1, y1) = (r.uniform(0.0, 1600.0 - w), r.uniform(200.0, 900.0 - h));
                [x1 as f32, y1 as f32, (x1 + w) as f32, (y1 + h) as f32]
            })
            .collect(),
    )
}

const THREADS: [usize; 2] = [1, 2];

fn config() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(1200))
}

fn bench_points_in_boxes(c: &mut Criterion) {
    let mut g = c.benchmark_group("points_in_boxes");
    for (name, (pts, boxes)) in [("frustum", pib_frustum()), ("cloud", pib_cloud())] {
        g.throughput(Throughput::Elements((pts.nrows() * boxes.nrows()) as u64));
        for nt in THREADS {
            fnp::par::set_num_threads(nt);
            g.bench_with_input(BenchmarkId::new(name, format!("{nt}t")), &nt, |b, _| {
                b.iter(|| {
                    fnp::par::install(|| {
                        fnp::boxes::points_in_boxes(black_box(pts.view()), black_box(boxes.view()), 0.01)
                    })
                })
            });
        }
    }
    g.finish();
}

fn bench_iou(c: &mut Criterion) {
    let mut g = c.benchmark_group("iou");
    g.throughput(Throughput::Elements(250_000));
    for (name, a, b) in [
        ("dense", bev_boxes(8.0, 2), bev_boxes(8.0, 5)),
        ("scene", bev_boxes(100.0, 2), bev_boxes(100.0, 5)),
    ] {
        for nt in THREADS {
            fnp::par::set_num_threads(nt);
            g.bench_with_input(
                BenchmarkId::new(format!("bev_{name}"), format!("{nt}t")),
                &nt,
                |bn, _| {
                    bn.iter(|| {
                        fnp::par::install(|| fnp::iou::iou_bev(black_box(a.view()), black_box(b.view())))
                    })
                },
            );
            g.bench_with_input(
                BenchmarkId::new(format!("3d_{name}"), format!("{nt}t")),
                &nt,
                |bn, _| {
                    bn.iter(|| {
                        fnp::par::install(|| fnp::iou::iou_3d(black_box(a.view()), black_box(b.view())))
                    })
                },
            );
        }
    }
    g.finish();
}

fn bench_project(c: &mut Criterion) {
    let (p, w, h) = cam_front();
    let (boxes, tgt) = proj_inputs(&p, w, h);
    let mut g = c.benchmark_group("project_iou");
    g.throughput(Throughput::Elements(boxes.nrows() as u64));
    for nt in THREADS {
        fnp::par::set_num_threads(nt);
        g.bench_with_input(
            BenchmarkId::new("project_boxes_clamp", format!("{nt}t")),
            &nt,
            |b, _| {
                b.iter(|| {
                    fnp::par::install(|| {
                        fnp::project::project_boxes(black_box(boxes.view()), &p, w, h, Projection::Clamp)
                    })
                })
            },
        );
        g.bench_with_input(
            BenchmarkId::new("project_boxes_clip", format!("{nt}t")),
            &nt,
            |b, _| {
                b.iter(|| {
                    fnp::par::install(|| {
                        fnp::project::project_boxes(
                            black_box(boxes.view()),
                            &p,
                            w,
                            h,
                            Projection::Clip { near: 0.1 },
                        )
                    })
                })
            },
        );
        g.bench_with_input(
            BenchmarkId::new("project_clamp+iou_2d_pairs", format!("{nt}t")),
            &nt,
            |b, _| {
                b.iter(|| {
                    fnp::par::install(|| {
                        let (r, _) =
                            fnp::project::project_boxes(black_box(boxes.view()), &p, w, h, Projection::Clamp);
                        let r = ndarray::ArrayView2::from_shape((boxes.nrows(), 4), &r).unwrap();
                        fnp::iou::iou_2d_pairs(r, tgt.view())
                    })
                })
            },
        );
    }
    g.finish();
}

fn bench_crop(c: &mut Criterion) {
    let (p, w, h) = cam_front();
    let (pts, _) = pib_cloud();
    let b2 = crop_boxes();
    let mut g = c.benchmark_group("crop_frustum");
    g.throughput(Throughput::Elements(pts.nrows() as u64));
    for nt in THREADS {
        fnp::par::set_num_threads(nt);
        g.bench_with_input(
            BenchmarkId::new("300k_pts_13_boxes", format!("{nt}t")),
            &nt,
            |b, _| {
                b.iter(|| {
                    fnp::par::install(|| {
                        fnp::frustum::crop_frustum(
                            black_box(pts.view()),
                            black_box(b2.view()),
                            &p,
                            w,
                            h,
                            1e-5,
                        )
                    })
                })
            },
        );
    }
    g.finish();
    fnp::par::set_num_threads(0);
}

criterion_group! {
    name = kernels;
    config = config();
    targets = bench_points_in_boxes, bench_iou, bench_project, bench_crop
}
criterion_main!(kernels);
