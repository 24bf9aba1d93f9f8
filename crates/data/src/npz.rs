//! `.npz` entries of any kind numpy writes: numeric arrays, unicode strings and object arrays
//! (pickled, as `np.savez` stores a dict), read without Python.
//!
//! The `.npy` header is read by `flowhoi_hoi_repr::npy::read_npy_header` (the workspace's one
//! header reader: `descr`, `fortran_order`, `shape`, bounded before allocating); object arrays go
//! through [`flowhoi_mano::pickle`], which runs the pickle machine on a value arena and never
//! executes anything.

use std::io::Read;
use std::path::{Path, PathBuf};

use flowhoi_hoi_repr::npy::read_npy_header;
use flowhoi_mano::pickle::{Dense, Id, Pickle, decode_numeric};

use crate::error::{Error, Result};

/// One `.npz` entry.
#[derive(Debug)]
pub enum NpzValue {
    /// A numeric array, widened to f64, C order.
    Array(Dense),
    /// A unicode string array's items (a 0-d array gives one).
    Text(Vec<String>),
    /// An object array: the pickle and its items (a 0-d array gives one).
    Object(Pickle, Vec<Id>),
}

/// The largest uncompressed/compressed size ratio an archive entry may declare (deflate's
/// limit is about 1032:1).
const MAX_DEFLATE_RATIO: u64 = 1100;

/// The entries of an `.npz` file, in archive order, named without `.npy`.
///
/// # Errors
/// [`Error::Io`] if the file cannot be read; [`Error::Npz`] naming the file and entry for a
/// corrupt archive, a malformed header, an unsupported dtype or a pickle that cannot be read.
///
/// # Example
/// ```no_run
/// let entries = flowhoi_data::npz::read_npz("grab/s1/mug_drink_1.npz")?;
/// for (name, _) in &entries {
///     println!("{name}");
/// }
/// # Ok::<(), flowhoi_data::Error>(())
/// ```
pub fn read_npz(path: impl AsRef<Path>) -> Result<Vec<(String, NpzValue)>> {
    let path = path.as_ref();
    let file = std::fs::File::open(path).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    let bad = |entry: &str, reason: String| Error::Npz {
        path: path.to_path_buf(),
        entry: entry.to_string(),
        reason,
    };
    let mut zip =
        zip::ZipArchive::new(file).map_err(|e| bad("", format!("not a zip archive: {e}")))?;
    let mut out = Vec::with_capacity(zip.len());
    for i in 0..zip.len() {
        let mut f = zip
            .by_index(i)
            .map_err(|e| bad("", format!("entry {i}: {e}")))?;
        let name = f.name().trim_end_matches(".npy").to_string();
        // The sizes come from the archive's headers. Deflate expands at most ~1032:1, so a
        // larger declared ratio is a forged header or a bomb; and no entry is read past what
        // it declares, nor preallocated past what the archive could hold.
        let (size, packed) = (f.size(), f.compressed_size());
        if size > packed.saturating_mul(MAX_DEFLATE_RATIO).max(1024) {
            return Err(bad(
                &name,
                format!(
                    "declares {size} bytes from {packed} compressed: more than deflate can \
                     expand (at most {MAX_DEFLATE_RATIO}:1)"
                ),
            ));
        }
        let cap = size
            .min(packed.saturating_mul(MAX_DEFLATE_RATIO))
            .min(1 << 26);
        let mut bytes = Vec::with_capacity(usize::try_from(cap).unwrap_or(0));
        (&mut f)
            .take(size)
            .read_to_end(&mut bytes)
            .map_err(|e| bad(&name, format!("corrupt or truncated entry: {e}")))?;
        let value = parse_npy(path, &name, &bytes)?;
        out.push((name, value));
    }
    Ok(out)
}

fn parse_npy(path: &Path, name: &str, b: &[u8]) -> Result<NpzValue> {
    let bad = |reason: String| Error::Npz {
        path: path.to_path_buf(),
        entry: name.to_string(),
        reason,
    };
    let mut reader = b;
    let (h, used) = read_npy_header(&mut reader, b.len() as u64).map_err(bad)?;
    let data = reader;
    debug_assert_eq!(data.len() as u64, b.len() as u64 - used);
    let n = h
        .shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| bad(format!("shape {:?} overflows", h.shape)))?;
    let descr = h.descr.as_str();
    if descr == "|O" {
        let p = Pickle::parse(&PathBuf::from(format!("{}:{name}", path.display())), data)
            .map_err(|e| bad(format!("object array: {e}")))?;
        let items = p
            .object_array(p.root())
            .ok_or_else(|| bad("object entry does not hold a numpy object array".into()))?;
        if items.len() != n {
            return Err(bad(format!(
                "{} objects for shape {:?}",
                items.len(),
                h.shape
            )));
        }
        return Ok(NpzValue::Object(p, items));
    }
    // By characters: a corrupted descr may hold any UTF-8 (found by fuzzing: slicing at byte 1
    // of 'ę' panicked).
    let mut chars = descr.chars();
    let (order, kind) = (chars.next(), chars.as_str());
    let little = order != Some('>');
    if let Some(chars) = kind.strip_prefix('U') {
        let k: usize = chars.parse().map_err(|_| bad(format!("dtype {descr}")))?;
        if n.checked_mul(k).and_then(|x| x.checked_mul(4)) != Some(data.len()) {
            return Err(bad(format!(
                "{} bytes of string data for {n} items of {k} characters",
                data.len()
            )));
        }
        let strings = (0..n)
            .map(|i| {
                data[i * k * 4..(i + 1) * k * 4]
                    .chunks_exact(4)
                    .map(|c| {
                        let w = [c[0], c[1], c[2], c[3]];
                        if little {
                            u32::from_le_bytes(w)
                        } else {
                            u32::from_be_bytes(w)
                        }
                    })
                    .take_while(|&u| u != 0)
                    .map(|u| char::from_u32(u).unwrap_or(char::REPLACEMENT_CHARACTER))
                    .collect()
            })
            .collect();
        return Ok(NpzValue::Text(strings));
    }
    let size: usize = kind
        .get(1..)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| bad(format!("unsupported dtype {descr}")))?;
    // Exactly the bytes the shape holds: fewer is a truncated entry, more a header length
    // that stops short of the data.
    if n.checked_mul(size) != Some(data.len()) {
        return Err(bad(format!(
            "{} data bytes for {n} values of {size} bytes",
            data.len()
        )));
    }
    let kind_char = kind.chars().next().unwrap_or('?');
    let values = decode_numeric(kind_char, size, little, &data[..n * size])
        .ok_or_else(|| bad(format!("unsupported dtype {descr}")))?;
    let values = if h.fortran_order {
        flowhoi_hoi_repr::npy::c_order_from_fortran(&h.shape, &values)
    } else {
        values
    };
    Ok(NpzValue::Array(Dense {
        shape: h.shape,
        data: values,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by fuzzing (`fuzz/regressions/grab_npz/multibyte_descr`): a dtype string starting
    /// with a multi-byte character made the kind slice panic.
    #[test]
    fn a_multibyte_dtype_is_an_error_not_a_panic() {
        let header = "{'descr': '\u{119}4', 'fortran_order': False, 'shape': (), }";
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        let h = format!(
            "{header}{}\n",
            " ".repeat(64 - (10 + header.len() + 1) % 64)
        );
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(&[0; 8]);
        assert!(parse_npy(Path::new("x.npz"), "x", &b).is_err());
    }

    /// An entry whose headers declare 4 GB from a 60-byte deflate stream
    /// (`scripts/make_hostile_fixtures.py`) is refused before any allocation of that size.
    #[test]
    fn a_forged_entry_size_is_refused() {
        let p =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/hostile/forged_size.npz");
        let e = read_npz(&p).unwrap_err();
        assert!(
            matches!(&e, Error::Npz { entry, .. } if entry == "motion")
                && e.to_string().contains("4294967294 bytes"),
            "{e}"
        );
    }

    /// The headers GRAB's archives hold (numbers, object arrays, strings), through the shared
    /// reader of `flowhoi_hoi_repr::npy`.
    #[test]
    fn headers_of_all_shapes() {
        let parse = |dict: &str| {
            let b = npy(dict, &[]);
            read_npy_header(&mut &b[..], b.len() as u64).map(|(h, used)| {
                assert_eq!(used, b.len() as u64);
                h
            })
        };
        let h = parse("{'descr': '<f8', 'fortran_order': False, 'shape': (3, 4), }").unwrap();
        assert_eq!(
            (h.descr.as_str(), h.fortran_order, h.shape),
            ("<f8", false, vec![3, 4])
        );
        let h = parse("{'descr': '|O', 'fortran_order': False, 'shape': (), }").unwrap();
        assert!(h.shape.is_empty());
        let h = parse("{'descr': '<U5', 'fortran_order': True, 'shape': (7,), }").unwrap();
        assert_eq!((h.fortran_order, h.shape), (true, vec![7]));
        assert!(parse("{'descr': '<f8'}").is_err());
    }

    /// An `.npy` entry as numpy writes it: magic, version 1, the header padded with spaces
    /// to a multiple of 64 bytes and ended by a newline.
    fn npy(header: &str, data: &[u8]) -> Vec<u8> {
        let mut h = header.to_string();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend((h.len() as u16).to_le_bytes());
        b.extend(h.as_bytes());
        b.extend(data);
        b
    }

    #[test]
    fn a_corrupted_header_length_is_an_error_not_garbage() {
        // GRAB's `framerate`: a 0-d float64.
        let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (), }";
        let good = npy(header, &120.0f64.to_le_bytes());
        let p = Path::new("s1/x.npz");
        match parse_npy(p, "framerate", &good).unwrap() {
            NpzValue::Array(d) => assert_eq!(d.data, [120.0]),
            other => panic!("{other:?}"),
        }
        // A header length 8 bytes short: the padding would be read as the value (6e-154).
        for delta in [-8i32, -1, 1, 8] {
            let mut bad = good.clone();
            let len = i32::from(u16::from_le_bytes([bad[8], bad[9]])) + delta;
            bad[8..10].copy_from_slice(&(len as u16).to_le_bytes());
            match parse_npy(p, "framerate", &bad) {
                Err(Error::Npz { entry, reason, .. }) => {
                    assert_eq!(entry, "framerate");
                    assert!(!reason.is_empty());
                }
                other => panic!("delta {delta}: {other:?}"),
            }
        }
        // Trailing or missing data bytes are errors too.
        let mut long = good.clone();
        long.extend([0u8; 8]);
        assert!(parse_npy(p, "framerate", &long).is_err());
        assert!(parse_npy(p, "framerate", &good[..good.len() - 1]).is_err());
        // A shape whose product overflows.
        let huge = npy(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296, 2), }",
            &[],
        );
        assert!(parse_npy(p, "x", &huge).is_err());
    }
}
