//! GeoJSON `Polygon` / `MultiPolygon` geometries (planar metres, e.g. a nuScenes drivable area
//! exported by the devkit) read into [`Polygon`]s.

use std::path::Path;

use lidar2map::{Error, Result};
use serde_json::Value;

use super::geometry::{Point2, Polygon};
use super::map_expansion::drop_closing_vertex;

fn ring(path: &Path, at: &str, v: &Value) -> Result<Vec<Point2>> {
    let arr =
        v.as_array().ok_or_else(|| Error::format(path, format!("{at}: expected an array of positions")))?;
    let mut out = Vec::with_capacity(arr.len());
    for (i, pos) in arr.iter().enumerate() {
        let xy = pos.as_array().filter(|a| a.len() >= 2);
        let (x, y) = match xy.map(|a| (a[0].as_f64(), a[1].as_f64())) {
            Some((Some(x), Some(y))) if x.is_finite() && y.is_finite() => (x, y),
            _ => return Err(Error::format(path, format!("{at}[{i}]: expected [x, y] numbers, found {pos}"))),
        };
        out.push([x, y]);
    }
    drop_closing_vertex(&mut out);
    Ok(out)
}

fn polygon(path: &Path, at: &str, v: &Value) -> Result<Polygon> {
    let rings =
        v.as_array().ok_or_else(|| Error::format(path, format!("{at}: expected an array of rings")))?;
    let mut it = rings.iter().enumerate();
    let exterior = match it.next() {
        Some((_, r)) => ring(path, &format!("{at}[0]"), r)?,
        None => return Err(Error::format(path, format!("{at}: a polygon needs an exterior ring"))),
    };
    let holes = it.map(|(i, r)| ring(path, &format!("{at}[{i}]"), r)).collect::<Result<Vec<_>>>()?;
    Ok(Polygon { exterior, holes })
}

/// Reads a GeoJSON file whose top level is a `Polygon` or `MultiPolygon` geometry (or a
/// `Feature` holding one).
pub fn read_polygons(path: &Path) -> Result<Vec<Polygon>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let doc: Value =
        serde_json::from_slice(&bytes).map_err(|e| Error::format(path, format!("not JSON: {e}")))?;
    let geometry =
        if doc.get("type").and_then(Value::as_str) == Some("Feature") { &doc["geometry"] } else { &doc };
    let kind = geometry.get("type").and_then(Value::as_str).unwrap_or("");
    let coords = &geometry["coordinates"];
    match kind {
        "Polygon" => Ok(vec![polygon(path, "coordinates", coords)?]),
        "MultiPolygon" => coords
            .as_array()
            .ok_or_else(|| Error::format(path, "coordinates: expected an array of polygons"))?
            .iter()
            .enumerate()
            .map(|(i, p)| polygon(path, &format!("coordinates[{i}]"), p))
            .collect(),
        other => Err(Error::format(path, format!("type: expected Polygon or MultiPolygon, found {other:?}"))),
    }
}
