//! The collision pass of `Road.step`: every vehicle pair (i < j) and every vehicle–object
//! pair, highway-env's circle pre-check, then SAT with the frame's displacement. A sweep along
//! x (or, when few vehicles check collisions, a list of the checkers) visits only the pairs
//! that can pass the pre-check, in highway-env's order, so the outcome is the same.

use super::neighbours::LaneCache;
use super::World;
use crate::driving::collision::{polygon, polygon_cs, polygons_intersect};
use crate::driving::vehicle::Object;

impl World {
    /// highway-env's collision pass (`for i, v in enumerate(vehicles): for other in
    /// vehicles[i+1:]: v.handle_collisions(other, dt)`, then every object): the same pairs in
    /// the same order, with those that cannot touch skipped (see [`candidate_pairs`]).
    ///
    /// [`candidate_pairs`]: Self::candidate_pairs
    pub(super) fn collide_all(&mut self, dt: f64) {
        let n = self.vehicles.len();
        let mut cache = std::mem::take(self.cache.0.get_mut());
        let checkers = self.vehicles.iter().filter(|v| v.check_collisions).count();
        if checkers < n && 4 * checkers <= n && cache.order.capacity() >= n {
            // Few vehicles check collisions (highway-fast-v0: the ego only), and a pair with
            // neither checking is skipped anyway: visit only the pairs with a checker, in the
            // same (i, j) order.
            cache.order.clear();
            for (k, v) in self.vehicles.iter().enumerate() {
                if v.check_collisions {
                    cache.order.push(k as u32);
                }
            }
            for i in 0..n {
                if self.vehicles[i].check_collisions {
                    for j in i + 1..n {
                        self.collide_vehicles(i, j, dt);
                    }
                } else {
                    for &j in cache.order.iter().filter(|&&j| j as usize > i) {
                        self.collide_vehicles(i, j as usize, dt);
                    }
                }
                for j in 0..self.objects.len() {
                    self.collide_object(i, j, dt);
                }
            }
        } else if !self.candidate_pairs(dt, &mut cache) {
            for i in 0..n {
                for j in i + 1..n {
                    self.collide_vehicles(i, j, dt);
                }
                for j in 0..self.objects.len() {
                    self.collide_object(i, j, dt);
                }
            }
        } else {
            // highway-env's order: for each i, the pairs (i, j > i), then i against every
            // object. Only pairs the sweep found can pass the circle pre-check.
            let mut k = 0;
            for i in 0..n {
                while k < cache.pairs.len() && cache.pairs[k].0 as usize == i {
                    self.collide_vehicles(i, cache.pairs[k].1 as usize, dt);
                    k += 1;
                }
                for j in 0..self.objects.len() {
                    self.collide_object(i, j, dt);
                }
            }
        }
        *self.cache.0.get_mut() = cache;
    }

    /// `step` without the sweep (the plain double loop), to test their equality.
    #[cfg(test)]
    pub(crate) fn step_unswept(&mut self, dt: f64) {
        self.integrate_all(dt);
        let n = self.vehicles.len();
        for i in 0..n {
            for j in i + 1..n {
                self.collide_vehicles(i, j, dt);
            }
            for j in 0..self.objects.len() {
                self.collide_object(i, j, dt);
            }
        }
        self.frames += 1;
    }

    /// Sweep and prune along x: every vehicle pair whose x distance is within a bound that no
    /// pair passing highway-env's circle pre-check can exceed, sorted as (i, j), i < j.
    /// Returns false (use the plain double loop) for small scenes or when the preallocated
    /// pair buffer would overflow.
    pub(super) fn candidate_pairs(&self, dt: f64, c: &mut LaneCache) -> bool {
        let n = self.vehicles.len();
        if n < 12 || c.order.capacity() < n || c.pairs.capacity() < 4 * n {
            return false;
        }
        let mut max_lw = 0.0f64;
        let mut max_reach = 0.0f64;
        c.order.clear();
        for (i, v) in self.vehicles.iter().enumerate() {
            max_lw = max_lw.max(v.length + v.width);
            max_reach = max_reach.max((v.speed * dt).abs());
            c.order.push(i as u32);
        }
        let bound = (max_lw + max_reach) * (1.0 + 1e-9) + 1e-9;
        let vs = &self.vehicles;
        c.order.sort_unstable_by(|&a, &b| {
            vs[a as usize].position[0]
                .total_cmp(&vs[b as usize].position[0])
                .then(a.cmp(&b))
        });
        c.pairs.clear();
        for a in 0..n {
            let ia = c.order[a] as usize;
            let xa = vs[ia].position[0];
            for b in a + 1..n {
                let ib = c.order[b] as usize;
                if vs[ib].position[0] - xa > bound {
                    break;
                }
                if c.pairs.len() == c.pairs.capacity() {
                    return false;
                }
                c.pairs.push((ia.min(ib) as u32, ia.max(ib) as u32));
            }
        }
        if !vs.iter().all(|v| v.position[0].is_finite()) {
            return false;
        }
        c.pairs.sort_unstable();
        true
    }

    pub(super) fn collide_vehicles(&mut self, i: usize, j: usize, dt: f64) {
        let (a, b) = (&self.vehicles[i], &self.vehicles[j]);
        if !(a.check_collisions || b.check_collisions) {
            return;
        }
        let (dx, dy) = (b.position[0] - a.position[0], b.position[1] - a.position[1]);
        if far_apart(
            dx,
            dy,
            a.length + a.width + b.length + b.width,
            a.speed * dt,
        ) {
            return;
        }
        if (dx * dx + dy * dy).sqrt() > (a.diagonal() + b.diagonal()) / 2.0 + a.speed * dt {
            return;
        }
        let pa = polygon_cs(a.position, a.direction(), a.length, a.width);
        let pb = polygon_cs(b.position, b.direction(), b.length, b.width);
        let (va, vb) = (a.velocity(), b.velocity());
        let c = polygons_intersect(&pa, &pb, [va[0] * dt, va[1] * dt], [vb[0] * dt, vb[1] * dt]);
        if c.will_intersect {
            let t = c.translation;
            self.vehicles[i].impact = Some([t[0] / 2.0, t[1] / 2.0]);
            self.vehicles[j].impact = Some([-t[0] / 2.0, -t[1] / 2.0]);
        }
        if c.intersecting {
            self.vehicles[i].crashed = true;
            self.vehicles[j].crashed = true;
        }
    }

    pub(super) fn collide_object(&mut self, i: usize, j: usize, dt: f64) {
        let (a, o) = (&self.vehicles[i], &self.objects[j]);
        // Objects keep highway-env's default `check_collisions = True`, so a pair is never
        // skipped on that account.
        let (dx, dy) = (o.position[0] - a.position[0], o.position[1] - a.position[1]);
        if far_apart(
            dx,
            dy,
            a.length + a.width + o.length + o.width,
            a.speed * dt,
        ) {
            return;
        }
        if separated_on_object_axes(a.position, a.diagonal(), (a.speed * dt).abs(), o) {
            return;
        }
        if (dx * dx + dy * dy).sqrt() > (a.diagonal() + o.diagonal()) / 2.0 + a.speed * dt {
            return;
        }
        let pa = polygon_cs(a.position, a.direction(), a.length, a.width);
        let po = polygon(o.position, o.heading, o.length, o.width);
        let va = a.velocity();
        let c = polygons_intersect(&pa, &po, [va[0] * dt, va[1] * dt], [0.0, 0.0]);
        let solid = o.solid;
        if c.will_intersect && solid {
            self.vehicles[i].impact = Some(c.translation);
        }
        if c.intersecting {
            if solid {
                self.vehicles[i].crashed = true;
                self.objects[j].crashed = true;
            } else {
                self.objects[j].hit = true;
            }
        }
    }
}

/// A cheap, conservative form of highway-env's circle pre-check: each diagonal is at most
/// length + width, so beyond `(Σ (l + w)) / 2 + reach` (with a relative margin far above
/// rounding) the exact test would skip the pair too. Pairs inside go to the exact test.
fn far_apart(dx: f64, dy: f64, sum_lw: f64, reach: f64) -> bool {
    let bound = (sum_lw / 2.0 + reach.abs()) * (1.0 + 1e-9) + 1e-9;
    dx * dx + dy * dy > bound * bound
}

/// True when, along one of the object's own axes, the vehicle's circumcircle grown by its
/// displacement lies wholly outside the object: SAT then separates both the static and the
/// swept intervals on that axis (one of the axes highway-env tests), so it would report
/// neither `intersecting` nor `will_intersect`. Skipping such pairs changes nothing.
pub(crate) fn separated_on_object_axes(p: [f64; 2], diag: f64, reach: f64, o: &Object) -> bool {
    let (c, s) = (o.heading.cos(), o.heading.sin());
    let (dx, dy) = (p[0] - o.position[0], p[1] - o.position[1]);
    let (u, v) = ((c * dx + s * dy).abs(), (-s * dx + c * dy).abs());
    let grow = (diag / 2.0 + reach) * (1.0 + 1e-9) + 1e-9;
    u - o.length / 2.0 > grow || v - o.width / 2.0 > grow
}
