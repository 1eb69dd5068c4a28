//! LZF decompression (the liblzf format PCD's `binary_compressed` uses).
//!
//! The stream is a sequence of runs, each starting with a control byte `c`:
//! - `c < 32`: a literal run; the next `c + 1` bytes are copied to the output.
//! - otherwise a back-reference: length `c >> 5` (when 7, plus the next byte), then the low
//!   byte of the distance; `len + 2` bytes are copied from `((c & 31) << 8) + low + 1` bytes
//!   back in the output (the ranges may overlap, repeating a short pattern).

/// The largest output a single compressed byte can stand for: a 3-byte back-reference copies at
/// most 7 + 255 + 2 = 264 bytes, i.e. 88 output bytes per input byte.
pub(super) const MAX_EXPANSION: u64 = 88;

/// Decompresses `input`, which must expand to exactly `expected_len` bytes.
///
/// # Errors
/// A message saying where the stream is corrupt: a run past the end of the input, a
/// back-reference before the start of the output, more or fewer bytes than expected.
pub(super) fn decompress(input: &[u8], expected_len: usize) -> Result<Vec<u8>, String> {
    let mut out: Vec<u8> = Vec::with_capacity(expected_len);
    let mut ip = 0usize;
    let past_end = |what: &str, at: usize| {
        format!("LZF stream: {what} at compressed byte {at} runs past the end of the {} bytes", input.len())
    };
    while let Some(&ctrl) = input.get(ip) {
        let run_at = ip;
        ip += 1;
        if ctrl < 32 {
            let len = usize::from(ctrl) + 1;
            let literal = input.get(ip..ip + len).ok_or_else(|| past_end("a literal run", run_at))?;
            check_room(out.len(), len, expected_len, run_at)?;
            out.extend_from_slice(literal);
            ip += len;
        } else {
            let mut len = usize::from(ctrl >> 5);
            if len == 7 {
                len += usize::from(*input.get(ip).ok_or_else(|| past_end("a back-reference", run_at))?);
                ip += 1;
            }
            let low = usize::from(*input.get(ip).ok_or_else(|| past_end("a back-reference", run_at))?);
            ip += 1;
            len += 2;
            let distance = (usize::from(ctrl & 0x1f) << 8) + low + 1;
            let start = out.len().checked_sub(distance).ok_or_else(|| {
                format!(
                    "LZF stream: back-reference at compressed byte {run_at} reaches {distance} bytes back \
                     but only {} bytes are decompressed",
                    out.len()
                )
            })?;
            check_room(out.len(), len, expected_len, run_at)?;
            if distance >= len {
                out.extend_from_within(start..start + len);
            } else {
                // Overlapping copy: each byte may be one this run has just written.
                for k in start..start + len {
                    let byte = out.get(k).copied().unwrap_or_default();
                    out.push(byte);
                }
            }
        }
    }
    if out.len() != expected_len {
        return Err(format!("LZF stream: decompressed to {} bytes, expected {expected_len}", out.len()));
    }
    Ok(out)
}

fn check_room(have: usize, adding: usize, expected_len: usize, run_at: usize) -> Result<(), String> {
    if have + adding > expected_len {
        Err(format!(
            "LZF stream: the run at compressed byte {run_at} would grow the output past the expected \
             {expected_len} bytes"
        ))
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn literal_runs_and_back_references() {
        // "abcabcabcX": literal "abc", back-ref len 6 distance 3 (overlapping), literal "X".
        let stream = [2, b'a', b'b', b'c', (4 << 5), 2, 0, b'X'];
        assert_eq!(decompress(&stream, 10).unwrap(), b"abcabcabcX");
        // Long back-reference: 1 literal byte then 7 + 100 + 2 = 109 copies of it.
        let stream = [0, b'z', 7 << 5, 100, 0];
        assert_eq!(decompress(&stream, 110).unwrap(), vec![b'z'; 110]);
        // Distance using the high bits: 300 literal bytes then copy 3 bytes from 300 back.
        let mut stream = Vec::new();
        let data: Vec<u8> = (0..300u32).map(|i| (i * 7 % 251) as u8).collect();
        for chunk in data.chunks(32) {
            stream.push(chunk.len() as u8 - 1);
            stream.extend_from_slice(chunk);
        }
        let distance = 300 - 1;
        stream.extend_from_slice(&[(1 << 5) | (distance >> 8) as u8, (distance & 0xff) as u8]);
        let out = decompress(&stream, 303).unwrap();
        assert_eq!(&out[..300], &data[..]);
        assert_eq!(&out[300..], &data[..3]);
    }

    #[test]
    fn corrupt_streams_are_errors() {
        let e = decompress(&[5, b'a', b'b'], 6).unwrap_err();
        assert!(e.contains("literal run at compressed byte 0"), "{e}");
        let e = decompress(&[0, b'a', (1 << 5), 4], 4).unwrap_err();
        assert!(e.contains("5 bytes back but only 1"), "{e}");
        let e = decompress(&[0, b'a', 1 << 5], 4).unwrap_err();
        assert!(e.contains("back-reference at compressed byte 2"), "{e}");
        let e = decompress(&[1, b'a', b'b'], 1).unwrap_err();
        assert!(e.contains("past the expected 1 bytes"), "{e}");
        let e = decompress(&[1, b'a', b'b'], 3).unwrap_err();
        assert!(e.contains("decompressed to 2 bytes, expected 3"), "{e}");
        assert_eq!(decompress(&[], 0).unwrap(), Vec::<u8>::new());
    }
}
