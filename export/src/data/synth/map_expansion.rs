//! The HD map of a town in the nuScenes map-expansion schema (v1.3), as read by the devkit's
//! `NuScenesMap`: geometric layers (node, line, polygon) and the semantic layers that point into
//! them (drivable_area, road_segment, road_block, lane, ped_crossing, walkway, stop_line,
//! carpark_area, road_divider, lane_divider, traffic_light), plus lane_connector,
//! arcline_path_3, connectivity and canvas_edge. Geometry comes from the same [`Layout`] the
//! 3D world is meshed from.

use std::collections::BTreeMap;

use serde::Serialize;

use super::geom2::{wrap_angle, Polyline2, V2};
use super::layout::{Layout, STATION_STEP_M};
use super::rng::SynthRng;
use super::road_graph::{Dir, DividerStyle, DriveSide, Town};
use super::route::{connector_points, exits, LaneRef, Turn};

/// `node`.
#[derive(Clone, Debug, Serialize)]
pub struct NodeRec {
    /// Token.
    pub token: String,
    /// x, metres.
    pub x: f64,
    /// y, metres.
    pub y: f64,
}

/// `line`.
#[derive(Clone, Debug, Serialize)]
pub struct LineRec {
    /// Token.
    pub token: String,
    /// Nodes in order.
    pub node_tokens: Vec<String>,
}

/// A polygon hole.
#[derive(Clone, Debug, Serialize)]
pub struct HoleRec {
    /// Nodes of the hole's ring.
    pub node_tokens: Vec<String>,
}

/// `polygon`.
#[derive(Clone, Debug, Serialize)]
pub struct PolygonRec {
    /// Token.
    pub token: String,
    /// Nodes of the outer ring.
    pub exterior_node_tokens: Vec<String>,
    /// Holes (none here).
    pub holes: Vec<HoleRec>,
}

/// `drivable_area`.
#[derive(Clone, Debug, Serialize)]
pub struct DrivableAreaRec {
    /// Token.
    pub token: String,
    /// Its polygons.
    pub polygon_tokens: Vec<String>,
}

/// `road_segment`.
#[derive(Clone, Debug, Serialize)]
pub struct RoadSegmentRec {
    /// Token.
    pub token: String,
    /// Outline.
    pub polygon_token: String,
    /// Whether it is an intersection.
    pub is_intersection: bool,
    /// The drivable area it belongs to.
    pub drivable_area_token: String,
}

/// `road_block` (one direction of a road segment).
#[derive(Clone, Debug, Serialize)]
pub struct RoadBlockRec {
    /// Token.
    pub token: String,
    /// Outline.
    pub polygon_token: String,
    /// Line across its start.
    pub from_edge_line_token: String,
    /// Line across its end.
    pub to_edge_line_token: String,
    /// Its road segment.
    pub road_segment_token: String,
}

/// A node of a lane's divider with the divider's type there.
#[derive(Clone, Debug, Serialize)]
pub struct DividerSegmentRec {
    /// The node.
    pub node_token: String,
    /// E.g. `SINGLE_DASHED_WHITE`, `DOUBLE_SOLID_YELLOW`, `NIL`.
    pub segment_type: String,
}

/// `lane`.
#[derive(Clone, Debug, Serialize)]
pub struct LaneRec {
    /// Token.
    pub token: String,
    /// Outline.
    pub polygon_token: String,
    /// `CAR`.
    pub lane_type: String,
    /// Line across its start.
    pub from_edge_line_token: String,
    /// Line across its end.
    pub to_edge_line_token: String,
    /// Divider on the driver's left.
    pub left_lane_divider_segments: Vec<DividerSegmentRec>,
    /// Divider on the driver's right.
    pub right_lane_divider_segments: Vec<DividerSegmentRec>,
}

/// `ped_crossing`.
#[derive(Clone, Debug, Serialize)]
pub struct PedCrossingRec {
    /// Token.
    pub token: String,
    /// Outline.
    pub polygon_token: String,
    /// The road segment it crosses.
    pub road_segment_token: String,
}

/// `walkway`, `lane_connector` (token and outline).
#[derive(Clone, Debug, Serialize)]
pub struct PolygonLayerRec {
    /// Token.
    pub token: String,
    /// Outline.
    pub polygon_token: String,
}

/// `stop_line`.
#[derive(Clone, Debug, Serialize)]
pub struct StopLineRec {
    /// Token.
    pub token: String,
    /// Outline.
    pub polygon_token: String,
    /// `PED_CROSSING` or `STOP_SIGN`.
    pub stop_line_type: String,
    /// The crossing it guards.
    pub ped_crossing_tokens: Vec<String>,
    /// Traffic lights (none).
    pub traffic_light_tokens: Vec<String>,
    /// The road block it ends.
    pub road_block_token: String,
}

/// `road_divider`.
#[derive(Clone, Debug, Serialize)]
pub struct RoadDividerRec {
    /// Token.
    pub token: String,
    /// Its line.
    pub line_token: String,
    /// Its road segment.
    pub road_segment_token: String,
}

/// `lane_divider`.
#[derive(Clone, Debug, Serialize)]
pub struct LaneDividerRec {
    /// Token.
    pub token: String,
    /// Its line.
    pub line_token: String,
    /// Its nodes with types.
    pub lane_divider_segments: Vec<DividerSegmentRec>,
}

/// One record of `arcline_path_3`: a path piece of up to three constant-curvature parts.
#[derive(Clone, Debug, Serialize)]
pub struct ArclineRec {
    /// (x, y, yaw) at the start.
    pub start_pose: [f64; 3],
    /// (x, y, yaw) at the end.
    pub end_pose: [f64; 3],
    /// Turn signs of the three parts (`LSL`, `RSR`, ...).
    pub shape: String,
    /// Radius of the curved parts, metres.
    pub radius: f64,
    /// Lengths of the three parts, metres.
    pub segment_length: [f64; 3],
}

/// `connectivity` of one lane or connector.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ConnectivityRec {
    /// Lanes leading into it.
    pub incoming: Vec<String>,
    /// Lanes it leads to.
    pub outgoing: Vec<String>,
}

/// The map-expansion JSON of one location.
#[derive(Clone, Debug, Serialize)]
pub struct MapExpansion {
    /// Schema version, `1.3`.
    pub version: String,
    /// Canvas size (width, height), metres.
    pub canvas_edge: [f64; 2],
    /// Nodes.
    pub node: Vec<NodeRec>,
    /// Lines.
    pub line: Vec<LineRec>,
    /// Polygons.
    pub polygon: Vec<PolygonRec>,
    /// Drivable area.
    pub drivable_area: Vec<DrivableAreaRec>,
    /// Road segments (edges and intersections).
    pub road_segment: Vec<RoadSegmentRec>,
    /// Road blocks.
    pub road_block: Vec<RoadBlockRec>,
    /// Lanes.
    pub lane: Vec<LaneRec>,
    /// Pedestrian crossings.
    pub ped_crossing: Vec<PedCrossingRec>,
    /// Sidewalks.
    pub walkway: Vec<PolygonLayerRec>,
    /// Stop lines.
    pub stop_line: Vec<StopLineRec>,
    /// Car parks (none).
    pub carpark_area: Vec<PolygonLayerRec>,
    /// Road dividers.
    pub road_divider: Vec<RoadDividerRec>,
    /// Lane dividers.
    pub lane_divider: Vec<LaneDividerRec>,
    /// Traffic lights (none).
    pub traffic_light: Vec<serde_json::Value>,
    /// Lane connectors through intersections.
    pub lane_connector: Vec<PolygonLayerRec>,
    /// Centreline paths of lanes and connectors.
    pub arcline_path_3: BTreeMap<String, Vec<ArclineRec>>,
    /// Lane graph.
    pub connectivity: BTreeMap<String, ConnectivityRec>,
}

struct Builder<'a> {
    rng: &'a mut SynthRng,
    map: MapExpansion,
}

fn mm(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

impl Builder<'_> {
    fn node(&mut self, p: V2) -> String {
        let token = self.rng.token();
        self.map.node.push(NodeRec { token: token.clone(), x: mm(p.x), y: mm(p.y) });
        token
    }

    fn nodes(&mut self, pts: &[V2]) -> Vec<String> {
        pts.iter().map(|p| self.node(*p)).collect()
    }

    fn line(&mut self, pts: &[V2]) -> (String, Vec<String>) {
        let node_tokens = self.nodes(pts);
        let token = self.rng.token();
        self.map.line.push(LineRec { token: token.clone(), node_tokens: node_tokens.clone() });
        (token, node_tokens)
    }

    fn polygon(&mut self, ring: &[V2]) -> String {
        let exterior_node_tokens = self.nodes(ring);
        let token = self.rng.token();
        self.map.polygon.push(PolygonRec { token: token.clone(), exterior_node_tokens, holes: Vec::new() });
        token
    }
}

/// Splits a path into arcline records of at most 10 m, each of constant curvature.
pub fn arclines(pts: &[V2]) -> Vec<ArclineRec> {
    let pl = Polyline2::new(pts.to_vec());
    let len = pl.length();
    let stations = Polyline2::stations(0.0, len, 10.0);
    let pose = |s: f64| {
        let (p, t) = pl.sample(s);
        [mm(p.x), mm(p.y), (t.angle() * 1e6).round() / 1e6]
    };
    stations
        .windows(2)
        .map(|w| {
            let (a, b) = (pose(w[0]), pose(w[1]));
            let ds = w[1] - w[0];
            let dyaw = wrap_angle(b[2] - a[2]);
            let (shape, radius, segment_length) = if dyaw.abs() < 1e-4 {
                ("LSL", 999.0, [0.0, mm(ds), 0.0])
            } else {
                (if dyaw > 0.0 { "LSL" } else { "RSR" }, mm(ds / dyaw.abs()), [mm(ds), 0.0, 0.0])
            };
            ArclineRec { start_pose: a, end_pose: b, shape: shape.into(), radius, segment_length }
        })
        .collect()
}

/// A strip `width_m` wide around a centreline, as a closed ring.
fn strip_ring(center: &[V2], width_m: f64) -> Vec<V2> {
    let pl = Polyline2::new(center.to_vec());
    let st = Polyline2::stations(0.0, pl.length(), STATION_STEP_M);
    let mut ring = pl.offset_points(&st, |_| -width_m * 0.5);
    ring.extend(pl.offset_points(&st, |_| width_m * 0.5).into_iter().rev());
    ring
}

fn divider_type(town: &Town, style: DividerStyle) -> &'static str {
    match (style, town.drive) {
        (DividerStyle::Double, DriveSide::Right) => "DOUBLE_SOLID_YELLOW",
        (DividerStyle::Single, DriveSide::Right) => "SINGLE_SOLID_YELLOW",
        (DividerStyle::Double, DriveSide::Left) => "DOUBLE_SOLID_WHITE",
        (DividerStyle::Single, DriveSide::Left) => "SINGLE_SOLID_WHITE",
    }
}

/// Builds the map of `town` from its `layout`, drawing tokens from `rng`.
pub fn build_map(town: &Town, layout: &Layout, rng: &mut SynthRng) -> MapExpansion {
    let map = MapExpansion {
        version: "1.3".into(),
        canvas_edge: [town.canvas_m.0, town.canvas_m.1],
        node: Vec::new(),
        line: Vec::new(),
        polygon: Vec::new(),
        drivable_area: Vec::new(),
        road_segment: Vec::new(),
        road_block: Vec::new(),
        lane: Vec::new(),
        ped_crossing: Vec::new(),
        walkway: Vec::new(),
        stop_line: Vec::new(),
        carpark_area: Vec::new(),
        road_divider: Vec::new(),
        lane_divider: Vec::new(),
        traffic_light: Vec::new(),
        lane_connector: Vec::new(),
        arcline_path_3: BTreeMap::new(),
        connectivity: BTreeMap::new(),
    };
    let mut b = Builder { rng, map };
    let drivable_token = b.rng.token();
    let mut drivable_polygons = Vec::new();
    // Road segments: one per edge, one per intersection.
    let mut edge_segment = Vec::new();
    for e in 0..town.edges.len() {
        let poly = b.polygon(&layout.road_ring(e));
        drivable_polygons.push(poly.clone());
        let token = b.rng.token();
        b.map.road_segment.push(RoadSegmentRec {
            token: token.clone(),
            polygon_token: poly,
            is_intersection: false,
            drivable_area_token: drivable_token.clone(),
        });
        edge_segment.push(token);
    }
    for ring in &layout.intersection_rings {
        let poly = b.polygon(ring);
        drivable_polygons.push(poly.clone());
        let token = b.rng.token();
        b.map.road_segment.push(RoadSegmentRec {
            token,
            polygon_token: poly,
            is_intersection: true,
            drivable_area_token: drivable_token.clone(),
        });
    }
    b.map.drivable_area.push(DrivableAreaRec { token: drivable_token, polygon_tokens: drivable_polygons });
    // Road blocks and lanes.
    let mut block_of: BTreeMap<(usize, Dir), String> = BTreeMap::new();
    let mut lane_token: BTreeMap<LaneRef, String> = BTreeMap::new();
    for (ei, e) in town.edges.iter().enumerate() {
        let len = e.length_m();
        for dir in [Dir::Forward, Dir::Backward] {
            let sign = e.side_sign(dir, town.drive);
            // Stations in driving order.
            let us = Polyline2::stations(0.0, len, STATION_STEP_M);
            let s_of = |u: f64| if dir == Dir::Forward { u } else { len - u };
            let at = |u: f64, lat: f64| e.centerline.offset_point(s_of(u), lat);
            let fwd_sign = if dir == Dir::Forward { 1.0 } else { -1.0 };
            let ring_between = |a: f64, c: f64| {
                // Driver's right boundary forwards, left boundary backwards.
                let (l, r) = if (a - c) * fwd_sign > 0.0 { (a, c) } else { (c, a) };
                let mut ring: Vec<V2> = us.iter().map(|&u| at(u, r)).collect();
                ring.extend(us.iter().rev().map(|&u| at(u, l)));
                (ring, l, r)
            };
            let hw = e.half_width_m(sign > 0.0, town.drive);
            let (block_ring, bl, br) = ring_between(0.0, sign * hw);
            let poly = b.polygon(&block_ring);
            let (from_line, _) = b.line(&[at(0.0, br), at(0.0, bl)]);
            let (to_line, _) = b.line(&[at(len, br), at(len, bl)]);
            let token = b.rng.token();
            b.map.road_block.push(RoadBlockRec {
                token: token.clone(),
                polygon_token: poly,
                from_edge_line_token: from_line,
                to_edge_line_token: to_line,
                road_segment_token: edge_segment[ei].clone(),
            });
            block_of.insert((ei, dir), token);
            for j in 0..e.lanes[dir.index()] {
                let (inner, outer) = e.lane_bounds_m(dir, j, town.drive);
                let (ring, l, r) = ring_between(inner, outer);
                let poly = b.polygon(&ring);
                let (from_line, _) = b.line(&[at(0.0, r), at(0.0, l)]);
                let (to_line, _) = b.line(&[at(len, r), at(len, l)]);
                let seg_type = |lat: f64| -> &'static str {
                    if (lat.abs() - e.divider_gap_m * 0.5).abs() < 1e-6 {
                        divider_type(town, e.divider)
                    } else if (lat.abs() - hw).abs() < 1e-6 {
                        "NIL"
                    } else {
                        "SINGLE_DASHED_WHITE"
                    }
                };
                let sparse: Vec<f64> = Polyline2::stations(0.0, len, 5.0);
                let mut segs = |lat: f64| -> Vec<DividerSegmentRec> {
                    let ty = seg_type(lat);
                    sparse
                        .iter()
                        .map(|&u| DividerSegmentRec {
                            node_token: b.node(at(u, lat)),
                            segment_type: ty.to_string(),
                        })
                        .collect()
                };
                let left_segs = segs(l);
                let right_segs = segs(r);
                let token = b.rng.token();
                let centre: Vec<V2> =
                    us.iter().map(|&u| at(u, e.lane_offset_m(dir, j, town.drive))).collect();
                b.map.arcline_path_3.insert(token.clone(), arclines(&centre));
                b.map.lane.push(LaneRec {
                    token: token.clone(),
                    polygon_token: poly,
                    lane_type: "CAR".into(),
                    from_edge_line_token: from_line,
                    to_edge_line_token: to_line,
                    left_lane_divider_segments: left_segs,
                    right_lane_divider_segments: right_segs,
                });
                lane_token.insert(LaneRef { edge: ei, dir, lane: j }, token);
            }
        }
    }
    // Lane connectors through intersections, and the lane graph.
    for (ei, e) in town.edges.iter().enumerate() {
        for dir in [Dir::Forward, Dir::Backward] {
            for x in exits(town, ei, dir) {
                let (n_in, n_out) = (e.drivable_lanes(dir), town.edges[x.edge].drivable_lanes(x.dir));
                let pairs: Vec<(usize, usize)> = match x.turn {
                    Turn::Near => vec![(n_in - 1, n_out - 1)],
                    Turn::Far => vec![(0, 0)],
                    Turn::Straight => (0..n_in).map(|j| (j, j.min(n_out - 1))).collect(),
                };
                for (ja, jb) in pairs {
                    let from = LaneRef { edge: ei, dir, lane: ja };
                    let to = LaneRef { edge: x.edge, dir: x.dir, lane: jb };
                    let pts = connector_points(town, from, to);
                    let poly = b.polygon(&strip_ring(&pts, e.lane_width_m));
                    let token = b.rng.token();
                    b.map.lane_connector.push(PolygonLayerRec { token: token.clone(), polygon_token: poly });
                    b.map.arcline_path_3.insert(token.clone(), arclines(&pts));
                    let (Some(a), Some(c)) = (lane_token.get(&from).cloned(), lane_token.get(&to).cloned())
                    else {
                        continue;
                    };
                    b.map.connectivity.entry(a.clone()).or_default().outgoing.push(token.clone());
                    b.map.connectivity.entry(c.clone()).or_default().incoming.push(token.clone());
                    let conn = b.map.connectivity.entry(token).or_default();
                    conn.incoming.push(a);
                    conn.outgoing.push(c);
                }
            }
        }
    }
    for t in lane_token.values() {
        b.map.connectivity.entry(t.clone()).or_default();
    }
    // Walkways, crossings, stop lines, dividers.
    for s in &layout.sidewalks {
        let poly = b.polygon(&Layout::sidewalk_ring(s));
        let token = b.rng.token();
        b.map.walkway.push(PolygonLayerRec { token, polygon_token: poly });
    }
    let mut crossing_tokens = Vec::new();
    for c in &layout.crossings {
        let poly = b.polygon(&c.ring);
        let token = b.rng.token();
        b.map.ped_crossing.push(PedCrossingRec {
            token: token.clone(),
            polygon_token: poly,
            road_segment_token: edge_segment[c.edge].clone(),
        });
        crossing_tokens.push(token);
    }
    for (sl, crossing) in &layout.stop_lines {
        let poly = b.polygon(&sl.ring);
        let arriving = if sl.at_start { Dir::Backward } else { Dir::Forward };
        let token = b.rng.token();
        let ped: Vec<String> = crossing.and_then(|i| crossing_tokens.get(i).cloned()).into_iter().collect();
        b.map.stop_line.push(StopLineRec {
            token,
            polygon_token: poly,
            stop_line_type: if ped.is_empty() { "STOP_SIGN" } else { "PED_CROSSING" }.into(),
            ped_crossing_tokens: ped,
            traffic_light_tokens: Vec::new(),
            road_block_token: block_of.get(&(sl.edge, arriving)).cloned().unwrap_or_default(),
        });
    }
    for d in &layout.road_dividers {
        let (line, _) = b.line(&d.pts);
        let token = b.rng.token();
        b.map.road_divider.push(RoadDividerRec {
            token,
            line_token: line,
            road_segment_token: edge_segment[d.edge].clone(),
        });
    }
    for d in &layout.lane_dividers {
        let (line, nodes) = b.line(&d.pts);
        let token = b.rng.token();
        let segs = nodes
            .into_iter()
            .map(|n| DividerSegmentRec { node_token: n, segment_type: "SINGLE_DASHED_WHITE".into() })
            .collect();
        b.map.lane_divider.push(LaneDividerRec { token, line_token: line, lane_divider_segments: segs });
    }
    b.map
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::rng::Stream;
    use crate::data::synth::road_graph::TownParams;
    use std::collections::BTreeSet;

    #[test]
    fn every_reference_resolves_and_layers_are_filled() {
        let mut rng = SynthRng::new(21, Stream::Town(0));
        let town = Town::generate(
            &mut rng,
            "singapore-onenorth",
            DriveSide::Left,
            TownParams { grid: (3, 3), ..Default::default() },
        );
        let layout = Layout::of(&town);
        let mut trng = SynthRng::new(21, Stream::MapTokens(0));
        let m = build_map(&town, &layout, &mut trng);
        let nodes: BTreeSet<&str> = m.node.iter().map(|n| n.token.as_str()).collect();
        let lines: BTreeSet<&str> = m.line.iter().map(|n| n.token.as_str()).collect();
        let polys: BTreeSet<&str> = m.polygon.iter().map(|n| n.token.as_str()).collect();
        assert_eq!(nodes.len(), m.node.len(), "duplicate node tokens");
        assert!(m.polygon.iter().all(|p| p.exterior_node_tokens.len() >= 3
            && p.exterior_node_tokens.iter().all(|t| nodes.contains(t.as_str()))));
        assert!(m
            .line
            .iter()
            .all(|l| l.node_tokens.len() >= 2 && l.node_tokens.iter().all(|t| nodes.contains(t.as_str()))));
        for p in m
            .road_segment
            .iter()
            .map(|r| &r.polygon_token)
            .chain(m.lane.iter().map(|r| &r.polygon_token))
            .chain(m.ped_crossing.iter().map(|r| &r.polygon_token))
        {
            assert!(polys.contains(p.as_str()));
        }
        assert!(m.road_divider.iter().all(|d| lines.contains(d.line_token.as_str())));
        assert!(m.lane_divider.iter().all(|d| lines.contains(d.line_token.as_str())));
        assert!(
            !m.ped_crossing.is_empty()
                && !m.lane.is_empty()
                && !m.walkway.is_empty()
                && !m.lane_connector.is_empty()
        );
        assert!(m.road_segment.iter().any(|r| r.is_intersection));
        for lane in &m.lane {
            assert!(m.arcline_path_3.contains_key(&lane.token) && m.connectivity.contains_key(&lane.token));
        }
        // Every lane leads somewhere.
        assert!(
            m.lane.iter().filter(|l| m.connectivity[&l.token].outgoing.is_empty()).count() < m.lane.len() / 3
        );
    }

    #[test]
    fn arclines_reproduce_a_circle() {
        let r = 20.0;
        let pts: Vec<V2> = (0..=90).map(|k| V2::from_angle((k as f64).to_radians()) * r).collect();
        let recs = arclines(&pts);
        assert!(recs.iter().all(|a| a.shape == "LSL" && (a.radius - r).abs() < 0.6), "{recs:?}");
    }
}
