//! The nuScenes map expansion (`maps/expansion/<location>.json`, schema 1.x): nodes, lines,
//! polygons and the semantic layers that HDMapNet's ground truth uses.
//!
//! Every reference is resolved at load time; a dangling one (a polygon naming an unknown
//! node, a lane naming an unknown polygon) is an [`Error::Format`] naming the file, the record
//! and the token.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use lidar2map::{Error, Result};
use serde::Deserialize;

use super::geometry::{two_longest_edges, Point2, Polygon, Polyline};
use super::rasterize::MapGeometry;

#[derive(Deserialize)]
struct RawNode {
    token: String,
    x: f64,
    y: f64,
}

#[derive(Deserialize)]
struct RawLine {
    token: String,
    node_tokens: Vec<String>,
}

#[derive(Deserialize)]
struct RawHole {
    node_tokens: Vec<String>,
}

#[derive(Deserialize)]
struct RawPolygon {
    token: String,
    exterior_node_tokens: Vec<String>,
    #[serde(default)]
    holes: Vec<RawHole>,
}

#[derive(Deserialize)]
struct PolygonRecord {
    token: String,
    polygon_token: String,
}

#[derive(Deserialize)]
struct LineRecord {
    token: String,
    line_token: String,
}

#[derive(Deserialize)]
struct DrivableRecord {
    token: String,
    polygon_tokens: Vec<String>,
}

#[derive(Deserialize)]
struct RawMap {
    #[serde(default)]
    version: Option<String>,
    node: Vec<RawNode>,
    line: Vec<RawLine>,
    polygon: Vec<RawPolygon>,
    drivable_area: Vec<DrivableRecord>,
    road_segment: Vec<PolygonRecord>,
    lane: Vec<PolygonRecord>,
    ped_crossing: Vec<PolygonRecord>,
    road_divider: Vec<LineRecord>,
    lane_divider: Vec<LineRecord>,
}

/// The layers of one map-expansion file that the ground truth needs, in the world frame
/// (metres), references resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct MapExpansion {
    /// The file read.
    pub path: PathBuf,
    /// The schema version (`"1.0"` when the file has none, as the devkit assumes).
    pub version: String,
    /// `road_segment` polygons.
    pub road_segments: Vec<Polygon>,
    /// `lane` polygons.
    pub lanes: Vec<Polygon>,
    /// `ped_crossing` polygons.
    pub ped_crossings: Vec<Polygon>,
    /// `road_divider` lines.
    pub road_dividers: Vec<Polyline>,
    /// `lane_divider` lines.
    pub lane_dividers: Vec<Polyline>,
    /// `drivable_area` polygons (every polygon of every record).
    pub drivable_areas: Vec<Polygon>,
}

struct Resolver<'a> {
    path: &'a Path,
    nodes: HashMap<&'a str, Point2>,
    lines: HashMap<&'a str, &'a RawLine>,
    polygons: HashMap<&'a str, &'a RawPolygon>,
}

impl<'a> Resolver<'a> {
    fn nodes_of(&self, owner: &str, field: &str, tokens: &[String]) -> Result<Vec<Point2>> {
        tokens
            .iter()
            .enumerate()
            .map(|(i, t)| {
                self.nodes.get(t.as_str()).copied().ok_or_else(|| {
                    Error::format(self.path, format!("{owner}: {field}[{i}] = {t}: no node with this token"))
                })
            })
            .collect()
    }

    fn polygon(&self, layer: &str, record: &str, token: &str) -> Result<Polygon> {
        let raw = self.polygons.get(token).ok_or_else(|| {
            Error::format(
                self.path,
                format!("{layer} {record}: polygon_token {token}: no polygon with this token"),
            )
        })?;
        let owner = format!("polygon {} (of {layer} {record})", raw.token);
        let mut exterior = self.nodes_of(&owner, "exterior_node_tokens", &raw.exterior_node_tokens)?;
        drop_closing_vertex(&mut exterior);
        let holes = raw
            .holes
            .iter()
            .enumerate()
            .map(|(h, hole)| {
                let mut ring =
                    self.nodes_of(&owner, &format!("holes[{h}].node_tokens"), &hole.node_tokens)?;
                drop_closing_vertex(&mut ring);
                Ok(ring)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Polygon { exterior, holes })
    }

    fn line(&self, layer: &str, record: &str, token: &str) -> Result<Polyline> {
        let raw = self.lines.get(token).ok_or_else(|| {
            Error::format(self.path, format!("{layer} {record}: line_token {token}: no line with this token"))
        })?;
        self.nodes_of(&format!("line {} (of {layer} {record})", raw.token), "node_tokens", &raw.node_tokens)
    }
}

/// Drops a repeated first vertex at the end of a ring.
pub(crate) fn drop_closing_vertex(ring: &mut Vec<Point2>) {
    if ring.len() > 1 && ring.first() == ring.last() {
        ring.pop();
    }
}

impl MapExpansion {
    /// Where the map of `location` lies under a nuScenes data root:
    /// `maps/expansion/<location>.json` (the devkit's layout since map expansion 1.1).
    pub fn path_for(dataroot: &Path, location: &str) -> PathBuf {
        dataroot.join("maps").join("expansion").join(format!("{location}.json"))
    }

    /// Reads and resolves a map-expansion file.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let raw: RawMap = serde_json::from_slice(&bytes)
            .map_err(|e| Error::format(path, format!("not a nuScenes map-expansion file: {e}")))?;
        let resolver = Resolver {
            path,
            nodes: raw.node.iter().map(|n| (n.token.as_str(), [n.x, n.y])).collect(),
            lines: raw.line.iter().map(|l| (l.token.as_str(), l)).collect(),
            polygons: raw.polygon.iter().map(|p| (p.token.as_str(), p)).collect(),
        };
        for n in &raw.node {
            if !(n.x.is_finite() && n.y.is_finite()) {
                return Err(Error::format(
                    path,
                    format!("node {}: x/y must be finite, found ({}, {})", n.token, n.x, n.y),
                ));
            }
        }
        let polygons = |layer: &str, records: &[PolygonRecord]| -> Result<Vec<Polygon>> {
            records.iter().map(|r| resolver.polygon(layer, &r.token, &r.polygon_token)).collect()
        };
        let lines = |layer: &str, records: &[LineRecord]| -> Result<Vec<Polyline>> {
            records.iter().map(|r| resolver.line(layer, &r.token, &r.line_token)).collect()
        };
        let mut drivable_areas = Vec::new();
        for record in &raw.drivable_area {
            for token in &record.polygon_tokens {
                drivable_areas.push(resolver.polygon("drivable_area", &record.token, token)?);
            }
        }
        Ok(MapExpansion {
            path: path.to_path_buf(),
            version: raw.version.clone().unwrap_or_else(|| "1.0".to_string()),
            road_segments: polygons("road_segment", &raw.road_segment)?,
            lanes: polygons("lane", &raw.lane)?,
            ped_crossings: polygons("ped_crossing", &raw.ped_crossing)?,
            road_dividers: lines("road_divider", &raw.road_divider)?,
            lane_dividers: lines("lane_divider", &raw.lane_divider)?,
            drivable_areas,
        })
    }

    /// The HDMapNet mapping onto the three classes: dividers = road_divider + lane_divider
    /// lines; pedestrian crossings = the two longest edges of each ped_crossing exterior;
    /// boundary areas = road_segment + lane polygons.
    pub fn to_map_geometry(&self) -> MapGeometry {
        MapGeometry {
            dividers: self.road_dividers.iter().chain(&self.lane_dividers).cloned().collect(),
            ped_crossing_lines: self
                .ped_crossings
                .iter()
                .flat_map(|p| two_longest_edges(&p.exterior))
                .collect(),
            boundary_areas: self.road_segments.iter().chain(&self.lanes).cloned().collect(),
        }
    }
}
