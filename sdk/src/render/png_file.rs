//! Writing and reading PNG files, atomically (a temporary file in the same folder, renamed).

use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Writes an 8-bit PNG of `colour` pixels, row-major from the top row.
///
/// # Shapes
/// - `data`: `[height, width, channels]` with 3 channels for RGB, 1 for greyscale.
pub(crate) fn write_png(
    path: &Path,
    width: usize,
    height: usize,
    colour: png::ColorType,
    data: &[u8],
) -> Result<()> {
    let channels = match colour {
        png::ColorType::Rgb => 3,
        png::ColorType::Grayscale => 1,
        other => return Err(Error::Internal(format!("write_png: unsupported colour type {other:?}"))),
    };
    let (w, h) = match (u32::try_from(width), u32::try_from(height)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => (w, h),
        _ => {
            return Err(Error::InvalidArgument(format!(
                "{}: a PNG needs 1 to {} pixels per side, found {width} x {height}",
                path.display(),
                u32::MAX
            )))
        }
    };
    if data.len() != width * height * channels {
        return Err(Error::Internal(format!(
            "write_png: {} bytes for {width} x {height} x {channels}",
            data.len()
        )));
    }
    let tmp = temporary_path(path);
    let result = (|| -> Result<()> {
        let file = File::create(&tmp).map_err(|e| Error::io(path, e))?;
        let mut out = BufWriter::new(file);
        {
            let mut encoder = png::Encoder::new(&mut out, w, h);
            encoder.set_color(colour);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header().map_err(|e| encoding_error(path, e))?;
            writer.write_image_data(data).map_err(|e| encoding_error(path, e))?;
            writer.finish().map_err(|e| encoding_error(path, e))?;
        }
        out.flush().map_err(|e| Error::io(path, e))?;
        let file = out.into_inner().map_err(|e| Error::io(path, e.into_error()))?;
        file.sync_all().map_err(|e| Error::io(path, e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Reads an 8-bit PNG: (width, height, colour type, pixels row-major from the top row).
pub(crate) fn read_png(path: &Path) -> Result<(usize, usize, png::ColorType, Vec<u8>)> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let decoder = png::Decoder::new(BufReader::new(file));
    let mut reader =
        decoder.read_info().map_err(|e| Error::format(path, format!("not a readable PNG: {e}")))?;
    let size = reader.output_buffer_size().ok_or_else(|| Error::format(path, "PNG too large to decode"))?;
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf).map_err(|e| Error::format(path, format!("PNG data: {e}")))?;
    if info.bit_depth != png::BitDepth::Eight {
        return Err(Error::format(path, format!("bit depth: expected 8, found {:?}", info.bit_depth)));
    }
    buf.truncate(info.buffer_size());
    Ok((info.width as usize, info.height as usize, info.color_type, buf))
}

fn temporary_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.tmp", std::process::id()))
}

fn encoding_error(path: &Path, e: png::EncodingError) -> Error {
    match e {
        png::EncodingError::IoError(io) => Error::io(path, io),
        other => Error::Internal(format!("{}: PNG encoding: {other}", path.display())),
    }
}
