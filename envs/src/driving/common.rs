//! Pieces every driving scenario shares: explicit scenes, the TTC cost, snapshots of a world.

use super::action::ActionType;
use super::collision::{polygon_cs, polygons_intersect};
use super::config::{finite, LaneSpec, ObjectSpec, SceneSpec, VehicleSpec};
use super::road::{LaneIndex, Route, RouteStep, MAX_ROUTE};
use super::vehicle::{speed_to_index, Kind, Object, Vehicle};
use super::world::{RoadEntity, World};
use crate::config::invalid;
use crate::{EnvError, SnapshotReader, SnapshotWriter};
use rand_chacha::ChaCha8Rng;

fn lane_of(world: &World, key: &str, l: &LaneSpec) -> Result<LaneIndex, EnvError> {
    let (from, to) = (world.network.node_id(&l.0), world.network.node_id(&l.1));
    match (from, to) {
        (Some(f), Some(t))
            if world
                .network
                .lane_number(LaneIndex::new(f, t, l.2))
                .is_some() =>
        {
            Ok(LaneIndex::new(f, t, l.2))
        }
        _ => Err(invalid(
            key,
            format!("no lane ({}, {}, {}) on this road", l.0, l.1, l.2),
        )),
    }
}

/// Builds vehicle `i` of an explicit scene. `ego_kind` is the class the action type gives the
/// ego; other vehicles default to IDM.
pub fn vehicle_from_spec(
    world: &World,
    i: usize,
    s: &VehicleSpec,
    ego_kind: Kind,
    is_ego: bool,
) -> Result<Vehicle, EnvError> {
    let key = |f: &str| format!("scene.vehicles[{i}].{f}");
    finite(&key("position[0]"), s.position[0])?;
    finite(&key("position[1]"), s.position[1])?;
    finite(&key("heading"), s.heading)?;
    finite(&key("speed"), s.speed)?;
    let kind = match s.kind.as_deref() {
        None => {
            if is_ego {
                ego_kind
            } else {
                Kind::Idm
            }
        }
        Some("mdp") => Kind::Mdp,
        Some("vehicle") => Kind::Plain,
        Some("controlled") => Kind::Controlled,
        Some("idm") => Kind::Idm,
        Some(other) => {
            return Err(invalid(
                key("kind"),
                format!("unknown kind `{other}`; valid: mdp, vehicle, controlled, idm"),
            ))
        }
    };
    if is_ego && kind != ego_kind {
        return Err(invalid(
            key("kind"),
            format!("the ego must be {ego_kind:?} under this action type, got {kind:?}"),
        ));
    }
    if !is_ego && kind == Kind::Mdp {
        return Err(invalid(key("kind"), "only the ego can be an mdp vehicle"));
    }
    let g = world.network.closest_lane(s.position, s.heading);
    let li = world.network.index_of(g);
    let mut v = Vehicle::new(kind, s.position, s.heading, s.speed, li, g);
    if let Some(t) = &s.target_lane_index {
        v.target_lane_index = lane_of(world, &key("target_lane_index"), t)?;
    }
    if let Some(ts) = s.target_speed {
        finite(&key("target_speed"), ts)?;
        v.target_speed = ts;
    }
    if kind == Kind::Mdp {
        v.speed_index = speed_to_index(v.target_speed, &world.target_speeds);
        v.target_speed = world.target_speeds[v.speed_index];
    }
    if let Some(d) = s.delta {
        finite(&key("delta"), d)?;
        v.delta = d;
    }
    v.timer = match s.timer {
        Some(t) => {
            finite(&key("timer"), t)?;
            t
        }
        None => super::road::py_mod(
            (s.position[0] + s.position[1]) * std::f64::consts::PI,
            world.idm.lane_change_delay,
        ),
    };
    if s.route.len() > MAX_ROUTE {
        return Err(invalid(key("route"), format!("at most {MAX_ROUTE} steps")));
    }
    let mut steps = Vec::with_capacity(s.route.len());
    for (k, (f, t, id)) in s.route.iter().enumerate() {
        let (Some(fi), Some(ti)) = (world.network.node_id(f), world.network.node_id(t)) else {
            return Err(invalid(
                format!("scene.vehicles[{i}].route[{k}]"),
                format!("unknown road ({f}, {t})"),
            ));
        };
        steps.push(RouteStep {
            from: fi,
            to: ti,
            id: *id,
        });
    }
    v.route = Route::from_steps(&steps).expect("length checked");
    v.routed = !steps.is_empty();
    if let Some(c) = s.check_collisions {
        v.check_collisions = c;
    }
    if let Some(e) = s.enable_lane_change {
        v.enable_lane_change = e;
    }
    v.crashed = s.crashed;
    v.yielding = s.yielding;
    Ok(v)
}

/// An object of an explicit scene (`solid` overrides the spec's flag, for landmarks).
pub fn object_from_spec(
    world: &World,
    key: &str,
    o: &ObjectSpec,
    solid: bool,
) -> Result<Object, EnvError> {
    let key = |f: &str| format!("{key}.{f}");
    finite(&key("position[0]"), o.position[0])?;
    finite(&key("position[1]"), o.position[1])?;
    finite(&key("heading"), o.heading)?;
    super::config::positive(&key("length"), o.length)?;
    super::config::positive(&key("width"), o.width)?;
    let g = world.network.closest_lane(o.position, o.heading);
    Ok(Object {
        position: o.position,
        heading: o.heading,
        length: o.length,
        width: o.width,
        solid,
        crashed: false,
        hit: false,
        lane_index: world.network.index_of(g),
        lane: g,
    })
}

/// Places an explicit scene's vehicles and objects on `world` (which holds the road).
pub fn place_scene(world: &mut World, scene: &SceneSpec, ego_kind: Kind) -> Result<(), EnvError> {
    if scene.vehicles.is_empty() {
        return Err(invalid(
            "scene.vehicles",
            "needs at least the ego (vehicle 0)",
        ));
    }
    if scene.vehicles.len() > super::config::MAX_VEHICLES {
        return Err(invalid(
            "scene.vehicles",
            format!("at most {} vehicles", super::config::MAX_VEHICLES),
        ));
    }
    world.vehicles.clear();
    world.objects.clear();
    if let Some(steps) = scene.road_steps {
        world.frames = steps;
    }
    let ego = scene.ego.unwrap_or(0);
    if ego >= scene.vehicles.len() {
        return Err(invalid(
            "scene.ego",
            format!("must index one of the {} vehicles", scene.vehicles.len()),
        ));
    }
    for (i, s) in scene.vehicles.iter().enumerate() {
        let v = vehicle_from_spec(world, i, s, ego_kind, i == ego)?;
        world.vehicles.push(v);
    }
    world.ego = ego;
    for (i, o) in scene.objects.iter().enumerate() {
        let obj = object_from_spec(world, &format!("scene.objects[{i}]"), o, o.solid)?;
        world.objects.push(obj);
    }
    Ok(())
}

/// The ego's smallest time to collision, s (∞ when nothing closes in): for the nearest
/// vehicle or obstacle ahead and behind on the ego's lane and on its target lane, the bumper
/// gap along the lane over the closing speed along the lane (0 when the bodies already
/// overlap along the lane).
pub fn min_ttc(world: &World, ego: usize) -> f64 {
    let v = &world.vehicles[ego];
    let mut best = f64::INFINITY;
    let lanes = [v.lane_index, v.target_lane_index];
    let n = if v.kind.is_controlled() && v.target_lane_index != v.lane_index {
        2
    } else {
        1
    };
    for &li in &lanes[..n] {
        let lane = world.network.lane(li);
        let (s_e, _) = lane.local_coordinates(v.position);
        let along = |speed: f64, heading: f64, s: f64| speed * (heading - lane.heading_at(s)).cos();
        let ve = along(v.speed, v.heading, s_e);
        let (front, rear) = world.neighbours(Some(ego), v.position, li);
        for (t, ahead) in [(front, true), (rear, false)] {
            let Some(t) = t else { continue };
            let (p, speed, heading, length) = match t {
                RoadEntity::Vehicle(j) => {
                    let o = &world.vehicles[j];
                    (o.position, o.speed, o.heading, o.length)
                }
                RoadEntity::Object(j) => {
                    let o = &world.objects[j];
                    (o.position, 0.0, o.heading, o.length)
                }
            };
            let (s_o, _) = lane.local_coordinates(p);
            let vo = along(speed, heading, s_o);
            let half = (v.length + length) / 2.0;
            let (gap, closing) = if ahead {
                (s_o - s_e - half, ve - vo)
            } else {
                (s_e - s_o - half, vo - ve)
            };
            let ttc = if gap <= 0.0 {
                0.0
            } else if closing > 0.0 {
                gap / closing
            } else {
                f64::INFINITY
            };
            best = best.min(ttc);
        }
    }
    best
}

fn write_lane(w: &mut SnapshotWriter, l: LaneIndex) {
    w.u32(l.from as u32);
    w.u32(l.to as u32);
    w.u32(l.id as u32);
}

/// A restored float: finite and inside the envelope every reachable state stays in.
fn restored_float(r: &mut SnapshotReader<'_>, what: &str) -> Result<f64, EnvError> {
    crate::config::check_restored(what, r.f64()?, crate::snapshot::STATE_ENVELOPE)
}

fn read_lane(r: &mut SnapshotReader<'_>, world: &World) -> Result<LaneIndex, EnvError> {
    let (from, to, id) = (r.u32()?, r.u32()?, r.u32()?);
    if [from, to, id].iter().any(|&x| x >= u16::MAX as u32) {
        return Err(EnvError::InvalidSnapshot(
            "a lane index not on this road".into(),
        ));
    }
    let l = LaneIndex::new(from as u16, to as u16, id as u16);
    if world.network.lane_number(l).is_none() {
        return Err(EnvError::InvalidSnapshot(
            "a lane index not on this road".into(),
        ));
    }
    Ok(l)
}

/// Writes every vehicle and object of `world` (the road itself is config).
pub fn write_world(w: &mut SnapshotWriter, world: &World) {
    w.u64(world.frames);
    w.u32(world.ego as u32);
    w.u32(world.vehicles.len() as u32);
    for v in &world.vehicles {
        w.u8(v.kind.code());
        for x in [
            v.position[0],
            v.position[1],
            v.heading,
            v.speed,
            v.steering,
            v.acceleration,
        ] {
            w.f64(x);
        }
        write_lane(w, v.lane_index);
        w.bool(v.crashed);
        w.bool(v.impact.is_some());
        let imp = v.impact.unwrap_or([0.0; 2]);
        w.f64(imp[0]);
        w.f64(imp[1]);
        w.bool(v.check_collisions);
        for x in [
            v.length,
            v.width,
            v.min_speed,
            v.max_speed,
            v.target_speed,
            v.delta,
            v.timer,
        ] {
            w.f64(x);
        }
        write_lane(w, v.target_lane_index);
        w.u32(v.speed_index as u32);
        w.bool(v.enable_lane_change);
        w.bool(v.yielding);
        w.u32(v.yield_timer);
        w.bool(v.routed);
        let route = v.route.as_slice();
        w.u32(route.len() as u32);
        for s in route {
            w.u32(s.from as u32);
            w.u32(s.to as u32);
            w.u32(s.id.map_or(u32::MAX, |i| i as u32));
        }
    }
    w.u32(world.objects.len() as u32);
    for o in &world.objects {
        for x in [o.position[0], o.position[1], o.heading, o.length, o.width] {
            w.f64(x);
        }
        w.bool(o.solid);
        w.bool(o.crashed);
        w.bool(o.hit);
        write_lane(w, o.lane_index);
    }
}

/// Reads what [`write_world`] wrote into `world` (only on success is `world` changed).
pub fn read_world(
    r: &mut SnapshotReader<'_>,
    world: &mut World,
    max_vehicles: usize,
) -> Result<(), EnvError> {
    let bad = |m: &str| EnvError::InvalidSnapshot(m.to_string());
    let frames = r.u64()?;
    let ego = r.u32()? as usize;
    let n = r.u32()? as usize;
    if n > max_vehicles {
        return Err(bad("more vehicles than this instance allows"));
    }
    let mut vehicles = Vec::with_capacity(n);
    for _ in 0..n {
        let kind = Kind::from_code(r.u8()?).ok_or_else(|| bad("unknown vehicle kind"))?;
        let mut f = [0.0; 6];
        for x in &mut f {
            *x = restored_float(r, "vehicle state")?;
        }
        let lane_index = read_lane(r, world)?;
        let lane = world.network.lane_number(lane_index).expect("checked");
        let mut v = Vehicle::new(kind, [f[0], f[1]], f[2], f[3], lane_index, lane);
        v.steering = f[4];
        v.acceleration = f[5];
        v.crashed = r.bool()?;
        let has_impact = r.bool()?;
        let imp = [
            restored_float(r, "vehicle impact")?,
            restored_float(r, "vehicle impact")?,
        ];
        v.impact = has_impact.then_some(imp);
        v.check_collisions = r.bool()?;
        let mut g = [0.0; 7];
        for x in &mut g {
            *x = restored_float(r, "vehicle parameter")?;
        }
        [
            v.length,
            v.width,
            v.min_speed,
            v.max_speed,
            v.target_speed,
            v.delta,
            v.timer,
        ] = g;
        v.target_lane_index = read_lane(r, world)?;
        v.speed_index = r.u32()? as usize;
        if kind == Kind::Mdp && v.speed_index >= world.target_speeds.len() {
            return Err(bad("speed index out of range"));
        }
        v.enable_lane_change = r.bool()?;
        v.yielding = r.bool()?;
        v.yield_timer = r.u32()?;
        v.routed = r.bool()?;
        let len = r.u32()? as usize;
        if len > MAX_ROUTE {
            return Err(bad("route too long"));
        }
        let mut steps = [RouteStep::default(); MAX_ROUTE];
        for s in steps.iter_mut().take(len) {
            let (from, to, id) = (r.u32()?, r.u32()?, r.u32()?);
            // A step names a road segment and, unless u32::MAX, one of its lanes: both must
            // exist, or the next lane lookup on the route would find no lane.
            let fits = |x: u32| x < u16::MAX as u32;
            let lanes = if fits(from) && fits(to) {
                world.network.lanes_on(from as u16, to as u16)
            } else {
                0
            };
            if lanes == 0 || (id != u32::MAX && id as usize >= lanes) {
                return Err(bad("a route step not on this road"));
            }
            *s = RouteStep {
                from: from as u16,
                to: to as u16,
                id: (id != u32::MAX).then_some(id as u16),
            };
        }
        v.route = Route::from_steps(&steps[..len]).expect("length checked");
        vehicles.push(v);
    }
    let m = r.u32()? as usize;
    if m > max_vehicles {
        return Err(bad("too many objects"));
    }
    let mut objects = Vec::with_capacity(m);
    for _ in 0..m {
        let mut f = [0.0; 5];
        for x in &mut f {
            *x = restored_float(r, "object state")?;
        }
        let (solid, crashed, hit) = (r.bool()?, r.bool()?, r.bool()?);
        let lane_index = read_lane(r, world)?;
        let lane = world.network.lane_number(lane_index).expect("checked");
        objects.push(Object {
            position: [f[0], f[1]],
            heading: f[2],
            length: f[3],
            width: f[4],
            solid,
            crashed,
            hit,
            lane_index,
            lane,
        });
    }
    if n > 0 && ego >= n {
        return Err(bad("ego index out of range"));
    }
    world.frames = frames;
    world.ego = ego;
    world.vehicles.clear();
    world.vehicles.extend_from_slice(&vehicles);
    world.objects = objects;
    Ok(())
}

/// The state every driving episode keeps beside its world, in the order its snapshot starts.
pub struct EpisodeHeader {
    pub needs_reset: bool,
    pub time: f64,
    pub frames: u64,
    pub rng: ChaCha8Rng,
}

/// Writes the header every driving snapshot starts with.
pub fn write_episode(
    w: &mut SnapshotWriter,
    needs_reset: bool,
    time: f64,
    frames: u64,
    rng: &ChaCha8Rng,
) {
    w.bool(needs_reset);
    w.f64(time);
    w.u64(frames);
    w.rng(rng);
}

pub fn read_episode(r: &mut SnapshotReader) -> Result<EpisodeHeader, EnvError> {
    Ok(EpisodeHeader {
        needs_reset: r.bool()?,
        time: r.f64()?,
        frames: r.u64()?,
        rng: r.rng()?,
    })
}

/// The world that ends a snapshot, read into a copy of `live` (so refused bytes change nothing),
/// with every byte consumed.
pub fn read_last_world(
    mut r: SnapshotReader,
    live: &World,
    capacity: usize,
) -> Result<World, EnvError> {
    let mut world = live.clone();
    read_world(&mut r, &mut world, capacity)?;
    r.finish()?;
    Ok(world)
}

/// `cost`'s look-ahead: `world` copied into `what_if` and advanced by one policy step under
/// `action`; the live world and frame counter stay as they are.
pub fn look_ahead(
    action_type: &ActionType,
    sim_hz: u32,
    policy_hz: u32,
    world: &World,
    what_if: &mut World,
    frames: u64,
    action: &[f32],
) {
    what_if.copy_from(world);
    let mut frames = frames;
    simulate(action_type, sim_hz, policy_hz, what_if, &mut frames, action);
}

/// `AbstractEnv._simulate`: `simulation_frequency // policy_frequency` frames, the action applied
/// to the ego (vehicle 0) on the frame where `frames % per_step == 0` (the first), then
/// act all → step all (integrate, lanes, collisions). The `time` advance is the caller's.
pub fn simulate(
    action_type: &ActionType,
    sim_hz: u32,
    policy_hz: u32,
    world: &mut World,
    frames: &mut u64,
    action: &[f32],
) {
    let per_step = (sim_hz / policy_hz) as u64;
    let dt = 1.0 / sim_hz as f64;
    for _ in 0..per_step {
        if *frames % per_step == 0 {
            action_type.act(world, world.ego, action);
        }
        world.act();
        world.step(dt);
        *frames += 1;
    }
}

/// The ego's time to first contact when every vehicle keeps its velocity: the ego's rectangle
/// against every other vehicle's and every solid object's, sampled every `dt` up to `horizon`
/// (0 when already in contact, ∞ when none within the horizon). Used where lanes do not
/// describe the free space (parking).
pub fn min_ttc_swept(world: &World, ego: usize, horizon: f64, dt: f64) -> f64 {
    let e = &world.vehicles[ego];
    let ve = e.velocity();
    let steps = (horizon / dt).ceil().min(10_000.0) as usize;
    let mut best = f64::INFINITY;
    let reach = |pos: [f64; 2], diag: f64, speed: f64| {
        let (dx, dy) = (pos[0] - e.position[0], pos[1] - e.position[1]);
        (dx * dx + dy * dy).sqrt()
            <= (e.diagonal() + diag) / 2.0 + (e.speed.abs() + speed.abs()) * horizon
    };
    // Headings are constant along the sweep: one cos/sin per rectangle, the same values
    // `polygon` would compute at every sample.
    let cs_e = [e.heading.cos(), e.heading.sin()];
    let mut check = |p: [f64; 2], h: f64, l: f64, w: f64, v: [f64; 2], diag: f64| {
        let cs_o = [h.cos(), h.sin()];
        // Samples where the circumcircles are apart (with a margin far above rounding) cannot
        // intersect, so SAT runs only near contact; the first hit is unchanged.
        let apart = ((e.diagonal() + diag) / 2.0) * (1.0 + 1e-9) + 1e-9;
        for k in 0..=steps {
            let t = k as f64 * dt;
            if t >= best {
                break;
            }
            let ce = [e.position[0] + ve[0] * t, e.position[1] + ve[1] * t];
            let co = [p[0] + v[0] * t, p[1] + v[1] * t];
            let (dx, dy) = (co[0] - ce[0], co[1] - ce[1]);
            if dx * dx + dy * dy > apart * apart {
                continue;
            }
            let pe = polygon_cs(ce, cs_e, e.length, e.width);
            let po = polygon_cs(co, cs_o, l, w);
            if polygons_intersect(&pe, &po, [0.0; 2], [0.0; 2]).intersecting {
                best = t;
                break;
            }
        }
    };
    for (j, o) in world.vehicles.iter().enumerate() {
        if j != ego && reach(o.position, o.diagonal(), o.speed) {
            check(
                o.position,
                o.heading,
                o.length,
                o.width,
                o.velocity(),
                o.diagonal(),
            );
        }
    }
    let travel = e.speed.abs() * horizon;
    for o in world.objects.iter().filter(|o| o.solid) {
        if super::world::separated_on_object_axes(e.position, e.diagonal(), travel, o) {
            continue;
        }
        if reach(o.position, o.diagonal(), 0.0) {
            check(
                o.position,
                o.heading,
                o.length,
                o.width,
                [0.0; 2],
                o.diagonal(),
            );
        }
    }
    best
}
