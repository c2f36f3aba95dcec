//! Rectangle collisions by the separating-axis test with swept displacement
//! (highway-env `utils.are_polygons_intersecting`).

/// A rectangle's corners in highway-env's order, closed (the first corner repeated).
pub fn polygon(position: [f64; 2], heading: f64, length: f64, width: f64) -> [[f64; 2]; 5] {
    polygon_cs(position, [heading.cos(), heading.sin()], length, width)
}

/// [`polygon`] from a precomputed `[cos h, sin h]`.
pub fn polygon_cs(position: [f64; 2], [c, s]: [f64; 2], length: f64, width: f64) -> [[f64; 2]; 5] {
    let corners = [
        [-length / 2.0, -width / 2.0],
        [-length / 2.0, width / 2.0],
        [length / 2.0, width / 2.0],
        [length / 2.0, -width / 2.0],
    ];
    let mut out = [[0.0; 2]; 5];
    for (o, [x, y]) in out.iter_mut().zip(corners) {
        *o = [c * x + -s * y + position[0], s * x + c * y + position[1]];
    }
    out[4] = out[0];
    out
}

fn project(poly: &[[f64; 2]; 5], axis: [f64; 2]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for p in poly {
        let v = p[0] * axis[0] + p[1] * axis[1];
        if v < lo {
            lo = v;
        }
        if v > hi {
            hi = v;
        }
    }
    (lo, hi)
}

fn interval_distance(min_a: f64, max_a: f64, min_b: f64, max_b: f64) -> f64 {
    if min_a < min_b {
        min_b - max_a
    } else {
        min_a - max_b
    }
}

/// What the test found: overlapping now, overlapping within the displacement, and the minimum
/// translation vector (pointing from `b` to `a`) when `will_intersect`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    pub intersecting: bool,
    pub will_intersect: bool,
    pub translation: [f64; 2],
}

/// `are_polygons_intersecting(a, b, displacement_a, displacement_b)`.
pub fn polygons_intersect(
    a: &[[f64; 2]; 5],
    b: &[[f64; 2]; 5],
    disp_a: [f64; 2],
    disp_b: [f64; 2],
) -> Contact {
    let mut intersecting = true;
    let mut will_intersect = true;
    let mut min_distance = f64::INFINITY;
    let mut axis_t = [0.0; 2];
    for poly in [a, b] {
        for k in 0..4 {
            let (p1, p2) = (poly[k], poly[k + 1]);
            let n = [-p2[1] + p1[1], p2[0] - p1[0]];
            let norm = (n[0] * n[0] + n[1] * n[1]).sqrt();
            let normal = [n[0] / norm, n[1] / norm];
            let (mut min_a, mut max_a) = project(a, normal);
            let (min_b, max_b) = project(b, normal);
            if interval_distance(min_a, max_a, min_b, max_b) > 0.0 {
                intersecting = false;
            }
            let vp = normal[0] * (disp_a[0] - disp_b[0]) + normal[1] * (disp_a[1] - disp_b[1]);
            if vp < 0.0 {
                min_a += vp;
            } else {
                max_a += vp;
            }
            let distance = interval_distance(min_a, max_a, min_b, max_b);
            if distance > 0.0 {
                will_intersect = false;
            }
            if !intersecting && !will_intersect {
                break;
            }
            if distance.abs() < min_distance {
                min_distance = distance.abs();
                let ca = centre(a);
                let cb = centre(b);
                let d = [ca[0] - cb[0], ca[1] - cb[1]];
                axis_t = if d[0] * normal[0] + d[1] * normal[1] > 0.0 {
                    normal
                } else {
                    [-normal[0], -normal[1]]
                };
            }
        }
    }
    let translation = if will_intersect {
        [min_distance * axis_t[0], min_distance * axis_t[1]]
    } else {
        [0.0; 2]
    };
    Contact {
        intersecting,
        will_intersect,
        translation,
    }
}

/// numpy's `a[:-1].mean(axis=0)`: the sum of the four corners divided by 4.
fn centre(p: &[[f64; 2]; 5]) -> [f64; 2] {
    // numpy sums small float arrays pairwise from the left for fewer than 8 elements.
    [
        (((p[0][0] + p[1][0]) + p[2][0]) + p[3][0]) / 4.0,
        (((p[0][1] + p[1][1]) + p[2][1]) + p[3][1]) / 4.0,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn separated_touching_and_swept_rectangles() {
        let a = polygon([0.0, 0.0], 0.0, 5.0, 2.0);
        let far = polygon([10.0, 0.0], 0.0, 5.0, 2.0);
        let c = polygons_intersect(&a, &far, [0.0; 2], [0.0; 2]);
        assert!(!c.intersecting && !c.will_intersect);
        // 5 m apart on a 5 m car: the gap closes within a 6 m displacement of a.
        let c = polygons_intersect(&a, &far, [6.0, 0.0], [0.0; 2]);
        assert!(!c.intersecting && c.will_intersect);
        // The minimum translation: the swept interval [−2.5, 8.5] vs [7.5, 12.5] overlaps by 1 m
        // along x, pushing a back (−x).
        assert!((c.translation[0] + 1.0).abs() < 1e-12 && c.translation[1].abs() < 1e-12);
        let overlap = polygon([4.0, 0.5], 0.3, 5.0, 2.0);
        let c = polygons_intersect(&a, &overlap, [0.0; 2], [0.0; 2]);
        assert!(c.intersecting && c.will_intersect);
        // Side by side in adjacent lanes (4 m apart) never touch.
        let side = polygon([0.0, 4.0], 0.0, 5.0, 2.0);
        assert!(!polygons_intersect(&a, &side, [1.0, 0.0], [0.0; 2]).intersecting);
    }

    #[test]
    fn polygon_corners_rotate_about_the_centre() {
        let p = polygon([1.0, 2.0], std::f64::consts::FRAC_PI_2, 4.0, 2.0);
        // Rear-right corner (−2, −1) rotated by 90° is (1, −2), shifted by the centre.
        assert!((p[0][0] - 2.0).abs() < 1e-12 && (p[0][1] - 0.0).abs() < 1e-12);
        assert_eq!(p[4], p[0]);
    }
}
