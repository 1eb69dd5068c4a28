//! Annotations of a keyframe: the category / attribute / visibility vocabulary, the objects of a
//! scene (parked, driving, walking), and one `sample_annotation` per object near the ego, with
//! its LiDAR point count and a visibility level from occlusion rays cast from the LiDAR.

use parry3d::math::Vector;

use super::actors::{ActorKind, ActorShape};
use super::camera::CameraSpec;
use super::ego;
use super::geom2::V2;
use super::lidar::Sweep;
use super::preview::BoxInEgo;
use super::raycast::SceneView;
use super::rng::SynthRng;
use super::traffic::ActorState;
use super::writer::{InstanceRec, NamedRec, SampleAnnotationRec, SensorRec, Tables, VisibilityRec};
use lidar2map::pose::Pose;

/// Objects within this distance of the ego are annotated, metres.
const ANNOTATION_RADIUS_M: f64 = 60.0;

/// Where an object's pose comes from.
#[derive(Clone, Copy, Debug)]
pub(super) enum Source {
    Parked(usize),
    Driver(usize),
    Walker(usize),
}

pub(super) struct SceneObject {
    pub(super) source: Source,
    pub(super) shape: ActorShape,
    pub(super) instance: Option<usize>,
    pub(super) last_annotation: Option<usize>,
}

/// Token tables shared by every scene.
pub(super) struct Vocab {
    pub(super) lidar_sensor: String,
    pub(super) camera_sensors: Vec<String>,
    pub(super) category: Vec<(ActorKind, String)>,
    pub(super) vehicle_moving: String,
    pub(super) vehicle_stopped: String,
    pub(super) vehicle_parked: String,
    pub(super) pedestrian_moving: String,
    pub(super) pedestrian_standing: String,
}

pub(super) fn yaw_quaternion(yaw: f64) -> [f64; 4] {
    let r = |v: f64| (v * 1e9).round() / 1e9;
    [r((yaw * 0.5).cos()), 0.0, 0.0, r((yaw * 0.5).sin())]
}

pub(super) fn vocab(tables: &mut Tables, rng: &mut SynthRng, cams: &[CameraSpec]) -> Vocab {
    let lidar_sensor = rng.token();
    tables.sensor.push(SensorRec {
        token: lidar_sensor.clone(),
        channel: "LIDAR_TOP".into(),
        modality: "lidar".into(),
    });
    let camera_sensors = cams
        .iter()
        .map(|c| {
            let t = rng.token();
            tables.sensor.push(SensorRec {
                token: t.clone(),
                channel: c.channel.into(),
                modality: "camera".into(),
            });
            t
        })
        .collect();
    let category = ActorKind::ALL
        .iter()
        .map(|k| {
            let t = rng.token();
            tables.category.push(NamedRec {
                token: t.clone(),
                name: k.category().into(),
                description: k.description().into(),
            });
            (*k, t)
        })
        .collect();
    let mut attr = |name: &str, description: &str| {
        let t = rng.token();
        tables.attribute.push(NamedRec {
            token: t.clone(),
            name: name.into(),
            description: description.into(),
        });
        t
    };
    let vehicle_moving = attr("vehicle.moving", "Vehicle is moving.");
    let vehicle_stopped = attr(
        "vehicle.stopped",
        "Vehicle, with a driver/rider in/on it, is currently stationary but has an intent to move.",
    );
    let vehicle_parked = attr(
        "vehicle.parked",
        "Vehicle is stationary (usually for longer duration) with no immediate intent to move.",
    );
    let pedestrian_moving = attr("pedestrian.moving", "The human is moving.");
    let pedestrian_standing = attr("pedestrian.standing", "The human is standing.");
    for (token, level, description) in [
        ("1", "v0-40", "visibility of whole object is between 0 and 40%"),
        ("2", "v40-60", "visibility of whole object is between 40 and 60%"),
        ("3", "v60-80", "visibility of whole object is between 60 and 80%"),
        ("4", "v80-100", "visibility of whole object is between 80 and 100%"),
    ] {
        tables.visibility.push(VisibilityRec {
            description: description.into(),
            token: token.into(),
            level: level.into(),
        });
    }
    Vocab {
        lidar_sensor,
        camera_sensors,
        category,
        vehicle_moving,
        vehicle_stopped,
        vehicle_parked,
        pedestrian_moving,
        pedestrian_standing,
    }
}

/// The share of sample points on an object's box that the LiDAR can see.
pub(super) fn visible_fraction(
    view: &SceneView<'_>,
    origin: Vector,
    object: u32,
    st: &ActorState,
    z: f64,
    shape: &ActorShape,
) -> f64 {
    let f = V2::from_angle(st.yaw_rad);
    let l = f.left();
    let (hl, hw) = (shape.length_m * 0.45, shape.width_m * 0.45);
    let mut targets = vec![(st.pos, 0.5)];
    for (a, b) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
        targets.push((st.pos + f * (a * hl) + l * (b * hw), 0.5));
    }
    for (a, b) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
        targets.push((st.pos + f * (a * hl) + l * (b * hw), 0.75));
    }
    let seen = targets
        .iter()
        .filter(|(p, hfrac)| {
            let q = Vector::new(p.x as f32, p.y as f32, (z + shape.height_m * hfrac) as f32);
            let d = q - origin;
            let dist = d.length();
            if dist < 1e-3 {
                return true;
            }
            match view.cast(origin, d / dist, dist + 0.5) {
                None => true,
                Some(h) => h.object == object || h.range_m >= dist - 0.3,
            }
        })
        .count();
    seen as f64 / targets.len() as f64
}

/// Writes the annotations of one keyframe; returns the boxes in the ego frame (for the preview).
#[allow(clippy::too_many_arguments)]
pub(super) fn annotate(
    objects: &mut [SceneObject],
    obj_states: &[(ActorState, f64)],
    sweep: &Sweep,
    view: &SceneView<'_>,
    world_from_lidar: &Pose,
    ego_state: &ActorState,
    sample_token: &str,
    vocab: &Vocab,
    tables: &mut Tables,
    tok: &mut SynthRng,
) -> Vec<BoxInEgo> {
    let mut counts = vec![0usize; objects.len()];
    for &o in &sweep.objects {
        if let Some(c) = counts.get_mut(o as usize) {
            *c += 1;
        }
    }
    let t = world_from_lidar.translation_m();
    let origin = Vector::new(t[0] as f32, t[1] as f32, t[2] as f32);
    let ego_bev = ego::world_from_ego(ego_state).to_bev();
    let mut boxes = Vec::new();
    for (oi, o) in objects.iter_mut().enumerate() {
        let (st, z) = obj_states[oi];
        if st.pos.dist(ego_state.pos) > ANNOTATION_RADIUS_M {
            continue;
        }
        let vis = visible_fraction(view, origin, oi as u32, &st, z, &o.shape);
        let visibility = match vis {
            v if v < 0.4 => "1",
            v if v < 0.6 => "2",
            v if v < 0.8 => "3",
            _ => "4",
        };
        let attribute = match (o.shape.kind.is_vehicle(), o.source, st.speed_mps > 0.3) {
            (true, _, true) => &vocab.vehicle_moving,
            (true, Source::Parked(_), false) => &vocab.vehicle_parked,
            (true, _, false) => &vocab.vehicle_stopped,
            (false, _, true) => &vocab.pedestrian_moving,
            (false, _, false) => &vocab.pedestrian_standing,
        };
        let token = tok.token();
        let instance = match o.instance {
            Some(i) => i,
            None => {
                let category_token = vocab
                    .category
                    .iter()
                    .find(|(k, _)| *k == o.shape.kind)
                    .map(|(_, t)| t.clone())
                    .unwrap_or_default();
                tables.instance.push(InstanceRec {
                    token: tok.token(),
                    category_token,
                    nbr_annotations: 0,
                    first_annotation_token: token.clone(),
                    last_annotation_token: String::new(),
                });
                o.instance = Some(tables.instance.len() - 1);
                tables.instance.len() - 1
            }
        };
        let mut rec = SampleAnnotationRec {
            token: token.clone(),
            sample_token: sample_token.to_string(),
            instance_token: tables.instance[instance].token.clone(),
            visibility_token: visibility.into(),
            attribute_tokens: vec![attribute.clone()],
            translation: [st.pos.x, st.pos.y, z + o.shape.height_m * 0.5].map(|v| (v * 1e6).round() / 1e6),
            size: [o.shape.width_m, o.shape.length_m, o.shape.height_m].map(|v| (v * 1e4).round() / 1e4),
            rotation: yaw_quaternion(st.yaw_rad),
            prev: String::new(),
            next: String::new(),
            num_lidar_pts: counts[oi],
            num_radar_pts: 0,
        };
        if let Some(prev) = o.last_annotation {
            rec.prev = tables.sample_annotation[prev].token.clone();
            tables.sample_annotation[prev].next = token.clone();
        }
        tables.sample_annotation.push(rec);
        o.last_annotation = Some(tables.sample_annotation.len() - 1);
        let inst = &mut tables.instance[instance];
        inst.nbr_annotations += 1;
        inst.last_annotation_token = token;
        let (x, y) = ego_bev.world_to_ego(st.pos.x, st.pos.y);
        boxes.push(BoxInEgo {
            center: V2::new(x, y),
            yaw_rad: st.yaw_rad - ego_bev.yaw_rad,
            length_m: o.shape.length_m,
            width_m: o.shape.width_m,
        });
    }
    boxes
}
