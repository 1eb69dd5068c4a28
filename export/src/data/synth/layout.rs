//! The 2D layout of the town's surfaces, derived once from the [`Town`] plan and used by both the
//! 3D world (meshes the rays hit) and the HD map (polygons and lines): road strips, intersection
//! outlines, sidewalks, paint, crossings, stop lines and the divider lines.

use super::geom2::{right_normals, Polyline2, V2};
use super::road_graph::{Dir, DividerStyle, DriveSide, RoadEdge, Town};

/// Spacing of the layout's polylines along a road, metres.
pub const STATION_STEP_M: f64 = 1.0;
/// Dash and gap lengths of dashed lane dividers, metres.
pub const DASH_M: (f64, f64) = (3.0, 6.0);

/// Colour of a paint piece.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PaintColour {
    /// White.
    White,
    /// Yellow.
    Yellow,
}

/// What a paint piece marks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PaintKind {
    /// Part of a road divider (between directions).
    RoadDivider,
    /// A dash of a lane divider (between lanes of one direction).
    LaneDivider,
    /// A solid edge line near the curb.
    EdgeLine,
    /// A stop line.
    StopLine,
    /// A zebra stripe.
    Zebra,
}

/// A painted strip on the road.
#[derive(Clone, Debug)]
pub struct PaintPiece {
    /// Left outline.
    pub left: Vec<V2>,
    /// Right outline (same length as `left`).
    pub right: Vec<V2>,
    /// Colour.
    pub colour: PaintColour,
    /// What it marks.
    pub kind: PaintKind,
    /// The marking it belongs to (index below [`Layout::markings`]): one road divider line (both
    /// lines of a double one), one lane divider with all its dashes, one edge line, one stop line
    /// or one zebra crossing with all its stripes. A marking wears as a whole.
    pub marking: usize,
}

/// A road edge's carriageway between its curbs.
#[derive(Clone, Debug)]
pub struct RoadStrip {
    /// The edge.
    pub edge: usize,
    /// Left curb line, from the edge's start to its end.
    pub left: Vec<V2>,
    /// Right curb line.
    pub right: Vec<V2>,
    /// Curb height at each station, metres.
    pub curb_height_m: Vec<f64>,
}

/// A sidewalk: the strip between a curb line and its outer edge.
#[derive(Clone, Debug)]
pub struct SidewalkStrip {
    /// Curb line.
    pub inner: Vec<V2>,
    /// Outer edge (same length).
    pub outer: Vec<V2>,
    /// Curb height per vertex, metres.
    pub curb_height_m: Vec<f64>,
    /// The road edge it runs along, when it does.
    pub edge: Option<usize>,
    /// Whether it is on the edge's left side.
    pub left_side: bool,
}

/// A divider line as drawn in the HD map (continuous, even where the paint is dashed).
#[derive(Clone, Debug)]
pub struct DividerLine {
    /// The edge.
    pub edge: usize,
    /// Line points.
    pub pts: Vec<V2>,
    /// Direction whose lanes it separates (lane dividers), or `None` for the road divider.
    pub dir: Option<Dir>,
    /// Index of the lane on the divider's inner side (lane dividers).
    pub inner_lane: usize,
}

/// A rectangle across the road at one end of an edge (crossings and stop lines).
#[derive(Clone, Debug)]
pub struct EndPatch {
    /// The edge.
    pub edge: usize,
    /// Whether it is at the edge's start.
    pub at_start: bool,
    /// Outline, counter-clockwise.
    pub ring: Vec<V2>,
}

/// Everything drawn on the ground.
#[derive(Clone, Debug, Default)]
pub struct Layout {
    /// One carriageway per edge (same order as `town.edges`).
    pub roads: Vec<RoadStrip>,
    /// One outline per intersection (same order as `town.intersections`).
    pub intersection_rings: Vec<Vec<V2>>,
    /// Sidewalks along edges and around intersection corners.
    pub sidewalks: Vec<SidewalkStrip>,
    /// Road paint.
    pub paint: Vec<PaintPiece>,
    /// Road dividers.
    pub road_dividers: Vec<DividerLine>,
    /// Lane dividers.
    pub lane_dividers: Vec<DividerLine>,
    /// Zebra crossings.
    pub crossings: Vec<EndPatch>,
    /// Stop lines, with the index of the crossing in front of them.
    pub stop_lines: Vec<(EndPatch, Option<usize>)>,
    /// Number of markings ([`PaintPiece::marking`]).
    pub markings: usize,
}

fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

/// A paint strip along `cl` from `s0` to `s1` centred `lateral_m` left of it.
fn along(cl: &Polyline2, s0: f64, s1: f64, lateral_m: f64, width_m: f64) -> (Vec<V2>, Vec<V2>) {
    let st = Polyline2::stations(s0, s1, STATION_STEP_M);
    (
        cl.offset_points(&st, |_| lateral_m + width_m * 0.5),
        cl.offset_points(&st, |_| lateral_m - width_m * 0.5),
    )
}

/// A patch across the road: arc lengths `s0..s1`, lateral offsets `lat0..lat1`.
fn across(cl: &Polyline2, s0: f64, s1: f64, lat0: f64, lat1: f64) -> Vec<V2> {
    let (lo, hi) = (lat0.min(lat1), lat0.max(lat1));
    let (a, b) = (s0.min(s1), s0.max(s1));
    vec![cl.offset_point(a, hi), cl.offset_point(a, lo), cl.offset_point(b, lo), cl.offset_point(b, hi)]
}

impl Layout {
    /// Lays out the town.
    pub fn of(town: &Town) -> Layout {
        let mut out = Layout::default();
        let sw = town.sidewalk_width_m;
        for (ei, e) in town.edges.iter().enumerate() {
            let cl = &e.centerline;
            let len = e.length_m();
            let st = Polyline2::stations(0.0, len, STATION_STEP_M);
            let (hl, hr) = (e.half_width_m(true, town.drive), e.half_width_m(false, town.drive));
            let (ha, hb) =
                (town.intersections[e.from.0].curb_height_m, town.intersections[e.to.0].curb_height_m);
            let curb: Vec<f64> = st.iter().map(|s| lerp(ha, hb, s / len.max(1e-9))).collect();
            let left = cl.offset_points(&st, |_| hl);
            let right = cl.offset_points(&st, |_| -hr);
            out.sidewalks.push(SidewalkStrip {
                inner: left.clone(),
                outer: cl.offset_points(&st, |_| hl + sw),
                curb_height_m: curb.clone(),
                edge: Some(ei),
                left_side: true,
            });
            // The right sidewalk runs backwards so that its outer edge is on the far side too.
            let rev = |v: &[V2]| v.iter().rev().copied().collect::<Vec<V2>>();
            out.sidewalks.push(SidewalkStrip {
                inner: rev(&right),
                outer: rev(&cl.offset_points(&st, |_| -hr - sw)),
                curb_height_m: curb.iter().rev().copied().collect(),
                edge: Some(ei),
                left_side: false,
            });
            out.roads.push(RoadStrip { edge: ei, left, right, curb_height_m: curb });
            Self::edge_markings(&mut out, town, ei, e);
        }
        for n in 0..town.intersections.len() {
            out.intersection_rings.push(town.intersection_ring(n));
            let h = town.intersections[n].curb_height_m;
            for gap in town.curb_gaps(n) {
                let normals = right_normals(&gap.curve);
                let outer = gap.curve.iter().zip(&normals).map(|(p, nrm)| *p + *nrm * sw).collect();
                out.sidewalks.push(SidewalkStrip {
                    curb_height_m: vec![h; gap.curve.len()],
                    inner: gap.curve,
                    outer,
                    edge: None,
                    left_side: false,
                });
            }
        }
        out
    }

    fn edge_markings(out: &mut Layout, town: &Town, ei: usize, e: &RoadEdge) {
        let cl = &e.centerline;
        let drive = town.drive;
        let (ma, mb) =
            (e.end_markings(true, town.crossing_length_m), e.end_markings(false, town.crossing_length_m));
        let (p0, p1) = (ma.paint_start, e.length_m() - mb.paint_start);
        let (hl, hr) = (e.half_width_m(true, drive), e.half_width_m(false, drive));
        let divider_colour = if drive == DriveSide::Right { PaintColour::Yellow } else { PaintColour::White };
        if p1 > p0 + 1.0 {
            // Road divider: one map line at the centre, one or two painted lines.
            let st = Polyline2::stations(p0, p1, STATION_STEP_M);
            out.road_dividers.push(DividerLine {
                edge: ei,
                pts: cl.offset_points(&st, |_| 0.0),
                dir: None,
                inner_lane: 0,
            });
            let offsets: Vec<f64> = match e.divider {
                DividerStyle::Single => vec![0.0],
                DividerStyle::Double => vec![-(e.divider_gap_m * 0.5 - 0.06), e.divider_gap_m * 0.5 - 0.06],
            };
            let width = if e.divider == DividerStyle::Single { 0.15 } else { 0.1 };
            let marking = out.new_marking();
            for o in offsets {
                let (l, r) = along(cl, p0, p1, o, width);
                out.paint.push(PaintPiece {
                    left: l,
                    right: r,
                    colour: divider_colour,
                    kind: PaintKind::RoadDivider,
                    marking,
                });
            }
            // Lane dividers between lanes of one direction: continuous map line, dashed paint.
            for dir in [Dir::Forward, Dir::Backward] {
                for j in 0..e.lanes[dir.index()].saturating_sub(1) {
                    let (_, boundary) = e.lane_bounds_m(dir, j, drive);
                    out.lane_dividers.push(DividerLine {
                        edge: ei,
                        pts: cl.offset_points(&st, |_| boundary),
                        dir: Some(dir),
                        inner_lane: j,
                    });
                    let marking = out.new_marking();
                    let mut s = p0;
                    while s < p1 {
                        let s_end = (s + DASH_M.0).min(p1);
                        if s_end - s > 0.5 {
                            let (l, r) = along(cl, s, s_end, boundary, 0.12);
                            out.paint.push(PaintPiece {
                                left: l,
                                right: r,
                                colour: PaintColour::White,
                                kind: PaintKind::LaneDivider,
                                marking,
                            });
                        }
                        s += DASH_M.0 + DASH_M.1;
                    }
                }
            }
            if e.edge_lines {
                for lat in [hl - 0.35, -(hr - 0.35)] {
                    let (l, r) = along(cl, p0, p1, lat, 0.15);
                    let marking = out.new_marking();
                    out.paint.push(PaintPiece {
                        left: l,
                        right: r,
                        colour: PaintColour::White,
                        kind: PaintKind::EdgeLine,
                        marking,
                    });
                }
            }
        }
        for (at_start, m) in [(true, ma), (false, mb)] {
            let mut crossing_index = None;
            if let Some((c0, c1)) = m.crossing {
                let (s0, s1) = (e.s_from_end(at_start, c0), e.s_from_end(at_start, c1));
                out.crossings.push(EndPatch { edge: ei, at_start, ring: across(cl, s0, s1, -hr, hl) });
                crossing_index = Some(out.crossings.len() - 1);
                let marking = out.new_marking();
                let mut lat = -hr + 0.4;
                while lat + 0.5 <= hl - 0.3 {
                    let (a, b) = (s0.min(s1), s0.max(s1));
                    let (l, r) = along(cl, a, b, lat + 0.25, 0.5);
                    out.paint.push(PaintPiece {
                        left: l,
                        right: r,
                        colour: PaintColour::White,
                        kind: PaintKind::Zebra,
                        marking,
                    });
                    lat += 1.0;
                }
            }
            // The stop line spans the lanes arriving at this end.
            let arriving = if at_start { Dir::Backward } else { Dir::Forward };
            let sign = e.side_sign(arriving, drive);
            let (inner, outer) =
                (sign * e.divider_gap_m * 0.5, sign * (e.half_width_m(sign > 0.0, drive) - 0.2));
            let (s0, s1) = (e.s_from_end(at_start, m.stop_line.0), e.s_from_end(at_start, m.stop_line.1));
            let ring = across(cl, s0, s1, inner, outer);
            let (a, b) = (s0.min(s1), s0.max(s1));
            let mid = (inner + outer) * 0.5;
            let (l, r) = along(cl, a, b, mid, (outer - inner).abs());
            let marking = out.new_marking();
            out.paint.push(PaintPiece {
                left: l,
                right: r,
                colour: PaintColour::White,
                kind: PaintKind::StopLine,
                marking,
            });
            out.stop_lines.push((EndPatch { edge: ei, at_start, ring }, crossing_index));
        }
    }

    /// A new marking id.
    fn new_marking(&mut self) -> usize {
        self.markings += 1;
        self.markings - 1
    }

    /// The carriageway of edge `e` as a closed ring (left curb forwards, right curb backwards).
    pub fn road_ring(&self, e: usize) -> Vec<V2> {
        let Some(r) = self.roads.get(e) else { return Vec::new() };
        let mut ring = r.right.clone();
        ring.extend(r.left.iter().rev());
        ring
    }

    /// A sidewalk as a closed ring.
    pub fn sidewalk_ring(s: &SidewalkStrip) -> Vec<V2> {
        let mut ring = s.inner.clone();
        ring.extend(s.outer.iter().rev());
        ring
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synth::geom2::point_in_polygon;
    use crate::data::synth::rng::{Stream, SynthRng};
    use crate::data::synth::road_graph::TownParams;

    #[test]
    fn layout_has_every_kind_of_marking_and_dividers_lie_on_roads() {
        let mut rng = SynthRng::new(5, Stream::Town(0));
        let town = Town::generate(&mut rng, "boston-seaport", DriveSide::Right, TownParams::default());
        let l = Layout::of(&town);
        assert_eq!(l.roads.len(), town.edges.len());
        for kind in [PaintKind::RoadDivider, PaintKind::LaneDivider, PaintKind::StopLine, PaintKind::Zebra] {
            assert!(l.paint.iter().any(|p| p.kind == kind), "no {kind:?}");
        }
        assert!(!l.crossings.is_empty() && !l.lane_dividers.is_empty());
        // Every marking id is used, and the dashes of a lane divider share theirs.
        let mut used = vec![0usize; l.markings];
        for p in &l.paint {
            used[p.marking] += 1;
        }
        assert!(used.iter().all(|&n| n > 0));
        assert!(l.markings < l.paint.len(), "{} markings for {} pieces", l.markings, l.paint.len());
        for d in l.road_dividers.iter().chain(&l.lane_dividers) {
            let ring = l.road_ring(d.edge);
            for p in &d.pts {
                assert!(point_in_polygon(*p, &ring), "divider point {p:?} off edge {}", d.edge);
            }
        }
    }
}
