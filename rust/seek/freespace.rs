//! Free space: LiDAR rays that cross a candidate box and end behind it.
//!
//! A return is evidence that its ray, from the sensor (the LiDAR origin) to
//! the return, crosses empty space. A candidate box whose solid core is
//! crossed by rays that end *behind* it cannot be there: the object would
//! have stopped them. Returns in front of a box are no evidence against it
//! (an occluder explains them), nor are returns inside it.
//!
//! The core is the box shrunk on every side by `max(margin, fraction x side)`:
//! label boxes are loose (rays graze their rims), and thin or porous objects
//! (pedestrians, cyclists: their boxes hold legs, arms and wheels that rays
//! pass between) have no core at the default 0.4 m, so they are never
//! penalised. The search uses the count to re-rank its best candidates
//! (`Params::free_space_weight`, see `search`).

/// Share of each side that the core loses at least on each end.
pub const CORE_FRACTION: f64 = 0.25;

/// Half sizes of the core of a box of size `dims` (dx, dy, dz), or None when
/// the shrink leaves nothing.
pub fn core_half(dims: [f64; 3], margin: f64) -> Option<[f64; 3]> {
    let h = dims.map(|s| 0.5 * s - margin.max(CORE_FRACTION * s));
    // a core thinner than a millimetre is float noise of a side equal to twice the margin
    h.iter().all(|&v| v > 1e-3).then_some(h)
}

/// How many of `rays` (returns, LiDAR frame) end beyond box `b` on a ray from
/// the origin that crosses its core (slab test of the segment origin-return
/// against the core, in the box frame).
pub fn crossings(rays: &[[f32; 3]], b: &[f64; 7], margin: f64) -> u32 {
    let Some(h) = core_half([b[3], b[4], b[5]], margin) else {
        return 0;
    };
    let (s, c) = b[6].sin_cos();
    // the sensor in the box frame
    let o = [-b[0] * c - b[1] * s, b[0] * s - b[1] * c, -b[2]];
    let mut n = 0;
    for p in rays {
        let (dx, dy) = (p[0] as f64 - b[0], p[1] as f64 - b[1]);
        let e = [dx * c + dy * s, -dx * s + dy * c, p[2] as f64 - b[2]];
        let (mut t_in, mut t_out) = (0.0f64, 1.0f64);
        let mut hit = true;
        for a in 0..3 {
            let d = e[a] - o[a];
            if d.abs() < 1e-12 {
                if o[a].abs() > h[a] {
                    hit = false;
                    break;
                }
                continue;
            }
            let (t1, t2) = ((-h[a] - o[a]) / d, (h[a] - o[a]) / d);
            t_in = t_in.max(t1.min(t2));
            t_out = t_out.min(t1.max(t2));
        }
        // the segment enters the core and leaves it before reaching the return
        if hit && t_in < t_out && t_out < 1.0 - 1e-6 {
            n += 1;
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: march the segment; count when a sample strictly before the
    /// return is in the core and the return itself is not.
    fn march(rays: &[[f32; 3]], b: &[f64; 7], margin: f64) -> u32 {
        let Some(h) = core_half([b[3], b[4], b[5]], margin) else {
            return 0;
        };
        let (s, c) = b[6].sin_cos();
        let local = |q: [f64; 3]| {
            let (dx, dy) = (q[0] - b[0], q[1] - b[1]);
            [dx * c + dy * s, -dx * s + dy * c, q[2] - b[2]]
        };
        let inside = |q: [f64; 3]| (0..3).all(|a| q[a].abs() < h[a]);
        let mut n = 0;
        for p in rays {
            let p = p.map(|v| v as f64);
            let on = (0..4000).any(|k| inside(local(p.map(|v| v * k as f64 / 4000.0))));
            n += u32::from(on && !inside(local(p)));
        }
        n
    }

    #[test]
    fn counts_rays_through_the_core_only() {
        let b = [10.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0];
        let cases: [([f32; 3], u32); 6] = [
            ([20.0, 0.0, 0.0], 1), // behind, through the core
            ([5.0, 0.0, 0.0], 0),  // in front: occlusion, not evidence
            ([10.0, 0.0, 0.0], 0), // inside
            ([20.0, 5.0, 0.0], 0), // behind, beside the box
            ([20.0, 1.8, 0.0], 0), // behind, through the loose rim only
            ([30.0, 0.0, 0.5], 1), // behind, through the core
        ];
        for (p, want) in cases {
            assert_eq!(crossings(&[p], &b, 0.4), want, "{p:?}");
        }
        let all: Vec<[f32; 3]> = cases.iter().map(|c| c.0).collect();
        assert_eq!(crossings(&all, &b, 0.4), 2);
    }

    #[test]
    fn thin_boxes_have_no_core() {
        // a pedestrian at the largest searched scale, and a cyclist
        for b in [
            [8.0, 0.0, -0.8, 0.96, 0.72, 2.08, 0.3],
            [8.0, 0.0, -0.8, 2.11, 0.72, 2.08, 0.3],
        ] {
            assert!(core_half([b[3], b[4], b[5]], 0.4).is_none());
            assert_eq!(crossings(&[[16.0, 0.0, -1.0]], &b, 0.4), 0);
        }
        // a width of exactly twice the margin leaves no core either
        assert!(core_half([4.0, 0.6, 1.5], 0.3).is_none());
    }

    #[test]
    fn matches_a_ray_march_and_turns_with_the_scene() {
        let mut s = 0x2545_f491_4f6c_dd1d_u64;
        let mut next = || {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..30 {
            let b = [
                4.0 + 16.0 * next(),
                -6.0 + 12.0 * next(),
                -1.5 + 2.0 * next(),
                1.5 + 4.5 * next(),
                1.2 + 1.8 * next(),
                1.3 + 1.7 * next(),
                std::f64::consts::PI * next(),
            ];
            let r = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
            let rays: Vec<[f32; 3]> = (0..40)
                .map(|_| {
                    let t = -4.0 + 16.0 * next();
                    std::array::from_fn(|a| (b[a] + b[a] / r * t + 4.0 * (next() - 0.5)) as f32)
                })
                .collect();
            let got = crossings(&rays, &b, 0.3);
            let want = march(&rays, &b, 0.3);
            assert!(got.abs_diff(want) <= 1, "{got} vs {want}");
            // the same scene turned about the sensor
            let (sa, ca) = 0.7f64.sin_cos();
            let turn = |x: f64, y: f64| (x * ca - y * sa, x * sa + y * ca);
            let (x, y) = turn(b[0], b[1]);
            let b2 = [x, y, b[2], b[3], b[4], b[5], b[6] + 0.7];
            let rays2: Vec<[f32; 3]> = rays
                .iter()
                .map(|p| {
                    let (x, y) = turn(p[0] as f64, p[1] as f64);
                    [x as f32, y as f32, p[2]]
                })
                .collect();
            assert!(crossings(&rays2, &b2, 0.3).abs_diff(got) <= 1);
        }
    }
}
