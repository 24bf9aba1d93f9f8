//! numpy-compatible `.npy` / `.npz` I/O (C or Fortran order, either endianness), loadable by `numpy.load`
//! and readable from files numpy wrote. Arrays are read as `f32` or `f64`: float files directly,
//! integer and bool files converted (faces and kinematic trees in model files).
//!
//! Writes are atomic: data goes to a temporary file in the target directory, which is renamed
//! over the target only once it is complete, so a crash never leaves a half-written file.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::Path;

use npyz::{DType, NpyFile, Order, TypeChar, WriterBuilder};

use crate::error::{Error, Result};
use crate::layout::FrameLayout;
use crate::math::Real;
use crate::sequence::HoiSequence;

/// A dense, C-order array read from or written to numpy files.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::npy::NpyArray;
/// let a = NpyArray::new(vec![2, 3], vec![0.0f32; 6])?;
/// assert_eq!(a.shape(), &[2, 3]);
/// assert!(NpyArray::new(vec![2, 3], vec![0.0f32; 5]).is_err());
/// # Ok::<(), flowhoi_hoi_repr::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray<T> {
    shape: Vec<usize>,
    data: Vec<T>,
}

impl<T> NpyArray<T> {
    /// Wraps `data` with `shape`.
    ///
    /// # Errors
    /// [`Error::ShapeMismatch`] if the product of `shape` is not `data.len()`.
    pub fn new(shape: Vec<usize>, data: Vec<T>) -> Result<Self> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(Error::shape(
                "NpyArray",
                format!("{shape:?} ({n} values)"),
                data.len(),
            ));
        }
        Ok(NpyArray { shape, data })
    }

    /// The shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The values, C order.
    pub fn data(&self) -> &[T] {
        &self.data
    }

    /// The values, C order.
    pub fn into_data(self) -> Vec<T> {
        self.data
    }
}

/// Element types this module reads and writes.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::npy::NpyElement;
/// assert_eq!(<f32 as NpyElement>::from_f64(0.5), 0.5f32);
/// ```
pub trait NpyElement: Copy + npyz::Deserialize + npyz::AutoSerialize + private::Sealed {
    /// Converts from `f64` (for reading f8 files as f32, and the reverse).
    fn from_f64(v: f64) -> Self;
    /// Converts from `f32`.
    fn from_f32(v: f32) -> Self;
}

mod private {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

impl NpyElement for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    fn from_f32(v: f32) -> Self {
        v
    }
}

impl NpyElement for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
    fn from_f32(v: f32) -> Self {
        v.into()
    }
}

fn decode<T: NpyElement, R: Read>(npy: NpyFile<R>, path: &Path) -> Result<NpyArray<T>> {
    let fortran = npy.order() == Order::Fortran;
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let (kind, size) = match npy.dtype() {
        DType::Plain(ts)
            if matches!(
                ts.type_char(),
                TypeChar::Float | TypeChar::Int | TypeChar::Uint | TypeChar::Bool
            ) =>
        {
            (ts.type_char(), ts.size_field())
        }
        other => {
            return Err(Error::npy(
                path,
                format!(
                    "unsupported dtype {}; expected a float, integer or bool array",
                    other.descr()
                ),
            ));
        }
    };
    let io_err = |e: std::io::Error| Error::npy(path, format!("corrupt or truncated data: {e}"));
    // Integers are converted exactly when they fit the float type (faces, kinematic trees).
    let data: Vec<T> = match (kind, size) {
        // float16: the released scene feature bundles store their features so.
        (TypeChar::Float, 2) => npy
            .into_vec::<half::f16>()
            .map_err(io_err)?
            .into_iter()
            .map(|v| T::from_f32(v.to_f32()))
            .collect(),
        (TypeChar::Float, 4) => npy
            .into_vec::<f32>()
            .map_err(io_err)?
            .into_iter()
            .map(T::from_f32)
            .collect(),
        (TypeChar::Float, 8) => npy
            .into_vec::<f64>()
            .map_err(io_err)?
            .into_iter()
            .map(T::from_f64)
            .collect(),
        (TypeChar::Int, 1) => ints(npy.into_vec::<i8>().map_err(io_err)?),
        (TypeChar::Int, 2) => ints(npy.into_vec::<i16>().map_err(io_err)?),
        (TypeChar::Int, 4) => ints(npy.into_vec::<i32>().map_err(io_err)?),
        (TypeChar::Int, 8) => npy
            .into_vec::<i64>()
            .map_err(io_err)?
            .into_iter()
            .map(|v| T::from_f64(v as f64))
            .collect(),
        (TypeChar::Uint | TypeChar::Bool, 1) => ints(npy.into_vec::<u8>().map_err(io_err)?),
        (TypeChar::Uint, 2) => ints(npy.into_vec::<u16>().map_err(io_err)?),
        (TypeChar::Uint, 4) => ints(npy.into_vec::<u32>().map_err(io_err)?),
        (TypeChar::Uint, 8) => npy
            .into_vec::<u64>()
            .map_err(io_err)?
            .into_iter()
            .map(|v| T::from_f64(v as f64))
            .collect(),
        (k, other) => {
            return Err(Error::npy(
                path,
                format!("unsupported {k:?} width {other} bytes"),
            ));
        }
    };
    let data = if fortran {
        c_order_from_fortran(&shape, &data)
    } else {
        data
    };
    NpyArray::new(shape, data).map_err(|_| Error::npy(path, "data length does not match shape"))
}

/// Reorders `data` of `shape` from Fortran (first axis fastest) to C order (last axis fastest).
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::npy::c_order_from_fortran;
/// // A 2 x 3 matrix stored column by column.
/// let c = c_order_from_fortran(&[2, 3], &[1, 4, 2, 5, 3, 6]);
/// assert_eq!(c, vec![1, 2, 3, 4, 5, 6]);
/// ```
pub fn c_order_from_fortran<T: Copy>(shape: &[usize], data: &[T]) -> Vec<T> {
    if shape.len() < 2 || data.is_empty() {
        return data.to_vec();
    }
    let mut out = data.to_vec();
    let mut idx = vec![0usize; shape.len()];
    for &v in data {
        // `idx` walks the multi-index in Fortran order (first axis fastest).
        let c_index = idx.iter().zip(shape).fold(0, |acc, (&i, &n)| acc * n + i);
        out[c_index] = v;
        for (i, &n) in idx.iter_mut().zip(shape) {
            *i += 1;
            if *i < n {
                break;
            }
            *i = 0;
        }
    }
    out
}

fn ints<T: NpyElement, I: Into<f64>>(v: Vec<I>) -> Vec<T> {
    v.into_iter().map(|x| T::from_f64(x.into())).collect()
}

/// numpy's own cap on an `.npy` header (`max_header_size` of `numpy.lib.format`, numpy ≥ 1.24).
pub const MAX_HEADER_BYTES: usize = 10_000;

/// A stream that starts with a checked, canonical prelude, then the array's data.
type Checked<R> = std::io::Chain<std::io::Cursor<Vec<u8>>, R>;

/// Reads and checks an `.npy` prelude (magic, version, header length, header) from `reader`,
/// then hands npyz a canonical version-1 header rebuilt from what was parsed, followed by the
/// rest of the stream. `available` is the stream's length in bytes.
///
/// npyz sized a buffer by the header length field before reading it (13 bytes declaring a
/// 2.4 GB header), and its Python-literal parser backtracked without end on some headers
/// (found by fuzzing): here the length is bounded by the bytes there are and by numpy's own
/// cap, the header must be numpy's plain dict, and the data the shape declares must fit the
/// bytes after it.
fn open_npy<R: Read>(mut reader: R, available: u64, path: &Path) -> Result<NpyFile<Checked<R>>> {
    let bad = |reason: String| Error::npy(path, format!("not a valid .npy header: {reason}"));
    let (h, used) = read_npy_header(&mut reader, available).map_err(bad)?;
    if h.descr == "|O" {
        return Err(bad(
            "an object array (pickled Python objects), not a numeric one".into(),
        ));
    }
    let left = available.saturating_sub(used);
    let shape = match h.shape.as_slice() {
        [] => "()".to_string(),
        [d] => format!("({d},)"),
        dims => format!(
            "({})",
            dims.iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let size: u64 = h.descr[2..].parse().unwrap_or(0);
    let bytes = h
        .shape
        .iter()
        .try_fold(size, |n, &d| n.checked_mul(d as u64));
    if bytes.is_none_or(|b| b > left) {
        return Err(Error::npy(
            path,
            format!(
                "shape {:?} of {} needs {} bytes; {left} follow the header",
                h.shape,
                h.descr,
                bytes.map_or("over 2^64".into(), |b| b.to_string())
            ),
        ));
    }
    let canonical = format!(
        "{{'descr': '{}', 'fortran_order': {}, 'shape': {shape}, }}\n",
        h.descr,
        if h.fortran_order { "True" } else { "False" }
    );
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(canonical.len() as u16).to_le_bytes());
    out.extend_from_slice(canonical.as_bytes());
    NpyFile::new(std::io::Cursor::new(out).chain(reader))
        .map_err(|e| Error::npy(path, format!("not a valid .npy header: {e}")))
}

/// The fields of an `.npy` header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NpyHeader {
    /// The dtype: a plain byte-order + kind + size code (`<f4`, `|u1`, `<U5`), or `|O` for an
    /// object array (pickled Python objects).
    pub descr: String,
    /// True for column-major data.
    pub fortran_order: bool,
    /// The shape (empty for a scalar).
    pub shape: Vec<usize>,
}

/// Reads the prelude (magic, version, header length) and the header of an `.npy` stream of
/// `available` bytes: the one `.npy` header reader of the workspace (this module's arrays and
/// `flowhoi-data`'s object arrays in GRAB's `.npz` files both use it). Returns the header and
/// the bytes read; the data follows.
///
/// The header length is bounded by the bytes there are and by numpy's own cap
/// ([`MAX_HEADER_BYTES`]) before anything is allocated, and the header must be numpy's plain
/// dict ending in a newline (a corrupted length would otherwise read padding as data).
///
/// # Errors
/// A message saying what is wrong with the prelude or the header.
pub fn read_npy_header<R: Read>(
    reader: &mut R,
    available: u64,
) -> std::result::Result<(NpyHeader, u64), String> {
    let mut lead = [0u8; 8];
    reader
        .read_exact(&mut lead)
        .map_err(|_| "shorter than the 8-byte magic and version".to_string())?;
    if &lead[..6] != b"\x93NUMPY" {
        return Err("no \\x93NUMPY magic".into());
    }
    let (len, prelude) = match lead[6] {
        1 => {
            let mut b = [0u8; 2];
            reader
                .read_exact(&mut b)
                .map_err(|_| "truncated header length".to_string())?;
            (usize::from(u16::from_le_bytes(b)), 10u64)
        }
        2 | 3 => {
            let mut b = [0u8; 4];
            reader
                .read_exact(&mut b)
                .map_err(|_| "truncated header length".to_string())?;
            (
                usize::try_from(u32::from_le_bytes(b)).unwrap_or(usize::MAX),
                12,
            )
        }
        v => return Err(format!("unsupported version {v}.{}", lead[7])),
    };
    let left = available.saturating_sub(prelude);
    if len > MAX_HEADER_BYTES || len as u64 > left {
        return Err(format!(
            "a header of {len} bytes, in a file with {left} bytes after the prelude (numpy \
             writes at most {MAX_HEADER_BYTES})"
        ));
    }
    let mut header = vec![0u8; len];
    reader
        .read_exact(&mut header)
        .map_err(|_| format!("truncated: the header declares {len} bytes"))?;
    let text = std::str::from_utf8(&header)
        .ok()
        .filter(|t| t.is_ascii())
        .ok_or_else(|| "the header is not ASCII".to_string())?;
    let dict = text
        .strip_suffix('\n')
        .map(|t| t.trim_end_matches(' '))
        .filter(|d| d.starts_with('{') && d.ends_with('}'))
        .ok_or_else(|| format!("{len} bytes that do not end in a dict and a newline: {text:?}"))?;
    let h = parse_header(dict).ok_or_else(|| format!("malformed dict {dict:?}"))?;
    Ok((h, prelude + len as u64))
}

/// Parses numpy's header dict: `{'descr': '<f4', 'fortran_order': False, 'shape': (3, 4), }`
/// in any key order. The dtype must be a plain byte-order + kind + size code (`<f4`, `|u1`),
/// or `|O`.
fn parse_header(dict: &str) -> Option<NpyHeader> {
    let inner = dict.strip_prefix('{')?.strip_suffix('}')?;
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    let mut rest = inner.trim();
    while !rest.is_empty() {
        let r = rest.strip_prefix('\'')?;
        let (key, r) = r.split_once('\'')?;
        let r = r.trim_start().strip_prefix(':')?.trim_start();
        let r = match key {
            "descr" if descr.is_none() => {
                let r = r.strip_prefix('\'')?;
                let (d, r) = r.split_once('\'')?;
                let b = d.as_bytes();
                let ok = d == "|O"
                    || b.len() >= 3
                        && b.len() <= 4
                        && matches!(b[0], b'<' | b'>' | b'|' | b'=')
                        && b[1].is_ascii_alphabetic()
                        && b[2..].iter().all(u8::is_ascii_digit);
                if !ok {
                    return None;
                }
                descr = Some(d.to_string());
                r
            }
            "fortran_order" if fortran.is_none() => {
                if let Some(r) = r.strip_prefix("False") {
                    fortran = Some(false);
                    r
                } else {
                    fortran = Some(true);
                    r.strip_prefix("True")?
                }
            }
            "shape" if shape.is_none() => {
                let r = r.strip_prefix('(')?;
                let (dims, r) = r.split_once(')')?;
                let dims = dims
                    .split(',')
                    .map(str::trim)
                    .filter(|x| !x.is_empty())
                    .map(|x| {
                        // At most 19 digits: every such number fits a u64.
                        (x.len() <= 19 && x.bytes().all(|c| c.is_ascii_digit()))
                            .then(|| x.parse::<usize>().ok())
                            .flatten()
                    })
                    .collect::<Option<Vec<usize>>>()?;
                shape = Some(dims);
                r
            }
            _ => return None,
        };
        let r = r.trim_start();
        rest = match r.strip_prefix(',') {
            Some(r) => r.trim_start(),
            None if r.is_empty() => r,
            None => return None,
        };
    }
    Some(NpyHeader {
        descr: descr?,
        fortran_order: fortran?,
        shape: shape?,
    })
}

/// Reads a float `.npy` file (f32 or f64 on disk) as `T`.
///
/// # Errors
/// [`Error::Io`] if the file cannot be opened; [`Error::Npy`] if it is not a C-order float
/// array or is truncated.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::npy::{NpyArray, read_npy, write_npy};
/// let dir = tempfile::tempdir()?;
/// let path = dir.path().join("a.npy");
/// write_npy(&path, &NpyArray::new(vec![3], vec![1.0f64, 2.0, 3.0])?)?;
/// let back: NpyArray<f32> = read_npy(&path)?;
/// assert_eq!(back.data(), &[1.0, 2.0, 3.0]);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn read_npy<T: NpyElement>(path: impl AsRef<Path>) -> Result<NpyArray<T>> {
    let path = path.as_ref();
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    decode(open_npy(BufReader::new(file), len, path)?, path)
}

/// Writes a `.npy` file atomically (temporary file, then rename).
///
/// # Errors
/// [`Error::Io`] if the directory is not writable.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::npy::{NpyArray, read_npy, write_npy};
/// let dir = tempfile::tempdir()?;
/// let path = dir.path().join("x.npy");
/// write_npy(&path, &NpyArray::new(vec![2, 2], vec![1.0f32, 2.0, 3.0, 4.0])?)?;
/// assert_eq!(read_npy::<f32>(&path)?.shape(), &[2, 2]);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn write_npy<T: NpyElement>(path: impl AsRef<Path>, array: &NpyArray<T>) -> Result<()> {
    let path = path.as_ref();
    atomic_write(path, |file| {
        let shape: Vec<u64> = array.shape.iter().map(|&d| d as u64).collect();
        let mut w = BufWriter::new(file);
        let mut npy = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&shape)
            .writer(&mut w)
            .begin_nd()?;
        npy.extend(array.data.iter().copied())?;
        npy.finish()?;
        w.flush()
    })
}

/// Reads every float array of an `.npz` archive, sorted by name.
///
/// # Errors
/// [`Error::Io`] / [`Error::Npy`] as [`read_npy`], naming the archive and the entry.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::npy::{NpyArray, read_npz, write_npz};
/// let dir = tempfile::tempdir()?;
/// let path = dir.path().join("a.npz");
/// let a = NpyArray::new(vec![2], vec![1.0f32, 2.0])?;
/// write_npz(&path, &[("mean", &a)])?;
/// let back = read_npz::<f32>(&path)?;
/// assert_eq!(back[0].0, "mean");
/// assert_eq!(back[0].1, a);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn read_npz<T: NpyElement>(path: impl AsRef<Path>) -> Result<Vec<(String, NpyArray<T>)>> {
    let path = path.as_ref();
    let mut archive = open_npz(path)?;
    names_sorted(&archive)
        .into_iter()
        .map(|name| {
            let array = read_npz_entry(&mut archive, path, &name)?;
            Ok((name, array))
        })
        .collect()
}

/// Reads one named float array of an `.npz` archive.
///
/// # Errors
/// [`Error::MissingArray`] (listing what the archive has) if there is no such array, otherwise
/// as [`read_npz`].
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::npy::{NpyArray, read_npz_array, write_npz};
/// let dir = tempfile::tempdir()?;
/// let path = dir.path().join("stats.npz");
/// let mean = NpyArray::new(vec![3], vec![0.0f64, 1.0, 2.0])?;
/// write_npz(&path, &[("mean", &mean)])?;
/// assert_eq!(read_npz_array::<f64>(&path, "mean")?, mean);
/// assert!(read_npz_array::<f64>(&path, "std").is_err());
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn read_npz_array<T: NpyElement>(path: impl AsRef<Path>, name: &str) -> Result<NpyArray<T>> {
    let path = path.as_ref();
    let mut archive = open_npz(path)?;
    read_npz_entry(&mut archive, path, name)
}

type Archive = zip::ZipArchive<BufReader<File>>;

fn names_sorted(archive: &Archive) -> Vec<String> {
    let mut names: Vec<String> = archive
        .file_names()
        .filter_map(|n| n.strip_suffix(".npy"))
        .map(str::to_string)
        .collect();
    names.sort();
    names
}

fn open_npz(path: &Path) -> Result<Archive> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    zip::ZipArchive::new(BufReader::new(file))
        .map_err(|e| Error::npy(path, format!("not a valid .npz (zip) archive: {e}")))
}

fn read_npz_entry<T: NpyElement>(
    archive: &mut Archive,
    path: &Path,
    name: &str,
) -> Result<NpyArray<T>> {
    let available = names_sorted(archive).join(", ");
    let entry_path = path.join(name);
    let entry = match archive.by_name(&format!("{name}.npy")) {
        Ok(e) => e,
        Err(zip::result::ZipError::FileNotFound) => {
            return Err(Error::MissingArray {
                path: path.to_path_buf(),
                name: name.to_string(),
                available,
            });
        }
        Err(e) => return Err(Error::npy(&entry_path, format!("cannot read entry: {e}"))),
    };
    let size = entry.size();
    decode(open_npy(entry, size, &entry_path)?, &entry_path)
}

/// Writes named arrays to an `.npz` archive that `numpy.load` reads, atomically.
///
/// # Errors
/// [`Error::Io`] if the directory is not writable; [`Error::Npy`] if two arrays share a name
/// (one would be lost on reading), before anything is written.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::npy::{NpyArray, read_npz, write_npz};
/// let dir = tempfile::tempdir()?;
/// let path = dir.path().join("two.npz");
/// let a = NpyArray::new(vec![1], vec![1.0f32])?;
/// let b = NpyArray::new(vec![2], vec![2.0f32, 3.0])?;
/// write_npz(&path, &[("b", &b), ("a", &a)])?;
/// let names: Vec<String> = read_npz::<f32>(&path)?.into_iter().map(|(n, _)| n).collect();
/// assert_eq!(names, ["a", "b"]);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn write_npz<T: NpyElement>(
    path: impl AsRef<Path>,
    arrays: &[(&str, &NpyArray<T>)],
) -> Result<()> {
    let path = path.as_ref();
    // Two arrays of one name would both be written, and one of them lost on reading.
    for (i, (name, _)) in arrays.iter().enumerate() {
        if arrays[..i].iter().any(|(n, _)| n == name) {
            return Err(Error::Npy {
                path: path.to_path_buf(),
                reason: format!("two arrays are named `{name}`"),
            });
        }
    }
    atomic_write(path, |file| {
        let mut npz = npyz::npz::NpzWriter::new(BufWriter::new(file));
        // A fixed entry time (the zip epoch, 1980-01-01) instead of the clock: the same arrays
        // always give the same bytes.
        let options =
            zip::write::FileOptions::default().last_modified_time(zip::DateTime::default());
        for (name, array) in arrays {
            let shape: Vec<u64> = array.shape.iter().map(|&d| d as u64).collect();
            let mut w = npz
                .array::<T>(name, options)?
                .default_dtype()
                .shape(&shape)
                .begin_nd()?;
            w.extend(array.data.iter().copied())?;
            w.finish()?;
        }
        let mut inner = npz.zip_writer().finish().map_err(std::io::Error::other)?;
        inner.flush()
    })
}

/// Reads a whole regular file, like [`std::fs::read`], but never more than the size the file
/// had when opened: a device (`/dev/zero`), a FIFO or a directory is refused with
/// [`std::io::ErrorKind::InvalidInput`] instead of being read without end. The loaders of
/// every flowhoi crate read through it, so no input grows an allocation past its file size.
///
/// # Errors
/// The open or read error; `InvalidInput` for something that is not a regular file.
///
/// # Example
/// ```
/// use flowhoi_hoi_repr::npy::read_file;
/// let dir = tempfile::tempdir()?;
/// let p = dir.path().join("a.bin");
/// std::fs::write(&p, b"abc")?;
/// assert_eq!(read_file(&p)?, b"abc");
/// assert!(read_file(dir.path()).is_err());
/// # #[cfg(unix)]
/// assert_eq!(read_file("/dev/zero").unwrap_err().kind(), std::io::ErrorKind::InvalidInput);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn read_file(path: impl AsRef<Path>) -> std::io::Result<Vec<u8>> {
    let file = File::open(path.as_ref())?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file (a directory, device or pipe)",
        ));
    }
    let len = meta.len();
    // Preallocated up to 256 MiB: a sparse file may declare terabytes it does not hold; past
    // that the buffer grows only as bytes actually arrive.
    let mut bytes = Vec::with_capacity(usize::try_from(len.min(1 << 28)).unwrap_or(0));
    file.take(len).read_to_end(&mut bytes)?;
    Ok(bytes)
}

/// [`read_file`] as UTF-8 text (JSON, TOML, URDF): the same refusal of devices and pipes.
///
/// # Errors
/// As [`read_file`]; [`std::io::ErrorKind::InvalidData`] for bytes that are not UTF-8.
pub fn read_text(path: impl AsRef<Path>) -> std::io::Result<String> {
    String::from_utf8(read_file(path)?).map_err(|e| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("not UTF-8 text: {e}"),
        )
    })
}

/// Runs `write` on a temporary file next to `path`, syncs it, then renames it over `path`, so
/// that `path` is either the old file or the whole new one (the sibling crates' writers use
/// it too). The temporary file is `.flowhoi-<pid>-*.tmp`, staged in [`crate::staging`] until
/// the rename, so that an interrupted run removes it and a killed run's is swept later.
///
/// # Errors
/// [`Error::Io`] naming `path` if the temporary file cannot be created, written or renamed.
///
/// # Example
/// ```
/// use std::io::Write;
/// let dir = tempfile::tempdir()?;
/// let p = dir.path().join("a.txt");
/// flowhoi_hoi_repr::npy::atomic_write(&p, |f| f.write_all(b"hi"))?;
/// assert_eq!(std::fs::read(&p)?, b"hi");
/// #[cfg(unix)]
/// {
///     use std::os::unix::fs::PermissionsExt;
///     assert_eq!(std::fs::metadata(&p)?.permissions().mode() & 0o777, 0o644);
/// }
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn atomic_write(
    path: &Path,
    write: impl FnOnce(&mut File) -> std::io::Result<()>,
) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    // A run killed before its rename left `.flowhoi-<pid>-*.tmp` here: the first write into a
    // directory removes those of processes that are gone.
    crate::staging::sweep_stale_once(dir);
    let tmp = tempfile::Builder::new()
        .prefix(&crate::staging::temp_prefix())
        .suffix(crate::staging::TEMP_SUFFIX)
        .tempfile_in(dir)
        .map_err(|e| Error::io(path, e))?;
    // Staged until renamed or dropped, so that a signal handler can remove it.
    let staged = crate::staging::Staged::File(tmp.path().to_path_buf());
    crate::staging::stage(staged.clone()).map_err(|e| Error::io(path, e))?;
    let result = finish_atomic(path, tmp, write);
    crate::staging::unstage(&staged);
    result
}

fn finish_atomic(
    path: &Path,
    mut tmp: tempfile::NamedTempFile,
    write: impl FnOnce(&mut File) -> std::io::Result<()>,
) -> Result<()> {
    write(tmp.as_file_mut()).map_err(|e| Error::io(path, e))?;
    // Temporary files are created owner-only (0600); outputs get the usual 0644.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        tmp.as_file()
            .set_permissions(std::fs::Permissions::from_mode(0o644))
            .map_err(|e| Error::io(path, e))?;
    }
    tmp.as_file().sync_all().map_err(|e| Error::io(path, e))?;
    tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(())
}

impl HoiSequence {
    /// Reads a `[T, F]` float `.npy` (the released motion files, spec §1.6) in `layout`.
    ///
    /// # Errors
    /// [`Error::Npy`] for a bad file, [`Error::ShapeMismatch`] if it is not `[T, layout.dim()]`
    /// (the message names the file), [`Error::NonFinite`] for NaN or infinite values.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{HoiSequence, layout::FrameLayout};
    /// let dir = tempfile::tempdir()?;
    /// let path = dir.path().join("seq.npy");
    /// let seq = HoiSequence::zeros(&FrameLayout::GRAB_117, 3)?;
    /// seq.write_npy(&path)?;
    /// assert_eq!(HoiSequence::read_npy(&path, &FrameLayout::GRAB_117)?, seq);
    /// assert!(HoiSequence::read_npy(&path, &FrameLayout::GRASP_108).is_err());
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn read_npy(path: impl AsRef<Path>, layout: &'static FrameLayout) -> Result<HoiSequence> {
        let path = path.as_ref();
        let array: NpyArray<Real> = read_npy(path)?;
        match array.shape() {
            [_, f] if *f == layout.dim() => {}
            other => {
                return Err(Error::shape(
                    path.display().to_string(),
                    format!("[T, {}] for layout {}", layout.dim(), layout.name()),
                    format!("{other:?}"),
                ));
            }
        }
        HoiSequence::new(layout, array.into_data()).map_err(|e| match e {
            Error::NonFinite { index, value, .. } => Error::NonFinite {
                what: path.display().to_string(),
                index,
                value,
            },
            other => other,
        })
    }

    /// Writes the sequence as a `[T, F]` float32 `.npy`, atomically.
    ///
    /// # Errors
    /// [`Error::Io`] if the directory is not writable.
    ///
    /// # Example
    /// ```
    /// use flowhoi_hoi_repr::{FrameLayout, HoiSequence};
    /// let dir = tempfile::tempdir()?;
    /// HoiSequence::zeros(&FrameLayout::GRASP_108, 50)?.write_npy(dir.path().join("grasp.npy"))?;
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn write_npy(&self, path: impl AsRef<Path>) -> Result<()> {
        let array = NpyArray {
            shape: vec![self.frames(), self.dim()],
            data: self.as_slice().to_vec(),
        };
        write_npy(path, &array)
    }
}

#[cfg(test)]
mod tests {

    /// The `roundtrip_npz` fuzz target's find (`fuzz/regressions/roundtrip_npz/`): two arrays
    /// of one name were both written, and reading kept one.
    #[test]
    fn write_npz_refuses_a_name_twice_and_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("twice.npz");
        let a = NpyArray::new(vec![1], vec![1.0f32]).unwrap();
        let b = NpyArray::new(vec![2], vec![2.0f32, 3.0]).unwrap();
        let e = write_npz(&p, &[("Mean", &a), ("Std", &b), ("Mean", &b)]).unwrap_err();
        assert!(e.to_string().contains("two arrays are named `Mean`"), "{e}");
        assert!(!p.exists());
        write_npz(&p, &[("Mean", &a), ("Std", &b)]).unwrap();
        assert_eq!(read_npz::<f32>(&p).unwrap().len(), 2);
    }
    use super::*;

    #[test]
    fn truncated_and_garbage_files_are_typed_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.npy");
        write_npy(&path, &NpyArray::new(vec![4, 5], vec![1.5f32; 20]).unwrap()).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 7]).unwrap();
        let e = read_npy::<f32>(&path).unwrap_err();
        assert!(matches!(e, Error::Npy { .. }), "{e}");
        assert!(e.to_string().contains("x.npy"), "{e}");
        std::fs::write(&path, b"definitely not numpy").unwrap();
        assert!(matches!(read_npy::<f32>(&path), Err(Error::Npy { .. })));
        assert!(matches!(
            read_npy::<f32>(dir.path().join("missing.npy")),
            Err(Error::Io { .. })
        ));
    }

    #[test]
    fn integer_arrays_are_converted_and_others_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("i.npy");
        npyz::to_file_1d(&path, vec![1i32, -2, 3]).unwrap();
        assert_eq!(read_npy::<f64>(&path).unwrap().data(), &[1.0, -2.0, 3.0]);
        npyz::to_file_1d(&path, vec![7u64, 4_294_967_295]).unwrap();
        assert_eq!(
            read_npy::<f64>(&path).unwrap().data(),
            &[7.0, 4_294_967_295.0]
        );
        npyz::to_file_1d(&path, vec![1i16, 2]).unwrap();
        assert_eq!(read_npy::<f32>(&path).unwrap().data(), &[1.0, 2.0]);
        // A complex array is not something the loaders accept.
        let mut bytes = std::fs::read(&path).unwrap();
        let at = bytes.windows(3).position(|w| w == b"<i2").unwrap();
        bytes[at + 1] = b'c';
        bytes[at + 2] = b'8';
        // Two complex64 values: 16 bytes of data.
        bytes.extend_from_slice(&[0; 12]);
        std::fs::write(&path, &bytes).unwrap();
        let e = read_npy::<f64>(&path).unwrap_err().to_string();
        assert!(e.contains("unsupported dtype"), "{e}");
    }

    /// Found by fuzzing (`fuzz/regressions/npy/huge_header_length`,
    /// `fuzz/regressions/npz/slow_header`): 13 bytes declaring a 2.4 GB header made npyz
    /// allocate it; a header dict outside numpy's plain form sent npyz's literal parser into
    /// a search without end. Both are refused after reading at most the bytes there are.
    #[test]
    fn headers_are_bounded_and_plain_before_npyz_sees_them() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("h.npy");
        std::fs::write(&path, b"\x93NUMPY\x03\x002v\x00\x93N").unwrap();
        let e = read_npy::<f32>(&path).unwrap_err().to_string();
        assert!(
            e.contains("header of") && e.contains("bytes after the prelude"),
            "{e}"
        );
        for dict in [
            "{'descr': '<f4', 'fortran_order': False, 'shape': (1e999999999,), }",
            "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), 'extra': 1, }",
            "{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (2,), }",
            "{'descr': '<f4', 'fortran_order': False}",
        ] {
            let h = format!("{dict}\n");
            let mut b = b"\x93NUMPY\x01\x00".to_vec();
            b.extend_from_slice(&(h.len() as u16).to_le_bytes());
            b.extend_from_slice(h.as_bytes());
            b.extend_from_slice(&[0; 8]);
            std::fs::write(&path, &b).unwrap();
            let e = read_npy::<f32>(&path).unwrap_err().to_string();
            assert!(e.contains("malformed dict"), "{dict}: {e}");
        }
        // Data that the shape declares but the file does not hold.
        let h = "{'descr': '<f4', 'fortran_order': False, 'shape': (1000000000, 117), }\n";
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        std::fs::write(&path, &b).unwrap();
        let e = read_npy::<f32>(&path).unwrap_err().to_string();
        assert!(e.contains("468000000000 bytes; 0 follow"), "{e}");
    }

    #[test]
    fn npz_missing_array_lists_available() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.npz");
        let a = NpyArray::new(vec![1], vec![1.0f64]).unwrap();
        write_npz(&path, &[("mean", &a), ("std", &a)]).unwrap();
        let e = read_npz_array::<f64>(&path, "var").unwrap_err().to_string();
        assert!(e.contains("var") && e.contains("mean, std"), "{e}");
        assert_eq!(read_npz_array::<f64>(&path, "std").unwrap(), a);
    }

    #[test]
    fn sequence_with_nan_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("nan.npy");
        let mut data = vec![0.0f32; 2 * 117];
        data[130] = f32::NAN;
        write_npy(&path, &NpyArray::new(vec![2, 117], data).unwrap()).unwrap();
        match HoiSequence::read_npy(&path, &FrameLayout::GRAB_117) {
            Err(Error::NonFinite {
                what, index: 130, ..
            }) => assert!(what.contains("nan.npy")),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn failed_write_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.npy");
        let r = atomic_write(&path, |_| Err(std::io::Error::other("boom")));
        assert!(r.is_err());
        assert!(!path.exists());
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "temp file cleaned up"
        );
    }
}

#[cfg(test)]
mod f16_tests {
    use super::*;

    /// A float16 `.npy` as numpy writes it (`np.array([1.5, -2.0, 65504.0], dtype=np.float16)`).
    #[test]
    fn float16_arrays_are_widened() {
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        let mut header = "{'descr': '<f2', 'fortran_order': False, 'shape': (3,), }".to_string();
        while !(10 + header.len() + 1).is_multiple_of(64) {
            header.push(' ');
        }
        header.push('\n');
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        for v in [0x3E00u16, 0xC000, 0x7BFF] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("h.npy");
        std::fs::write(&p, bytes).unwrap();
        let a: NpyArray<f32> = read_npy(&p).unwrap();
        assert_eq!(a.data(), &[1.5, -2.0, 65504.0]);
    }
}

#[cfg(test)]
mod npz_time_tests {
    use super::*;

    /// Entries carry the zip epoch, not the clock, so equal arrays give equal files.
    #[test]
    fn npz_entries_have_a_fixed_time() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npz");
        let a = NpyArray::new(vec![2], vec![1.0f32, 2.0]).unwrap();
        write_npz(&p, &[("a", &a)]).unwrap();
        let mut z = zip::ZipArchive::new(std::fs::File::open(&p).unwrap()).unwrap();
        let t = z.by_index(0).unwrap().last_modified();
        assert_eq!(
            (t.year(), t.month(), t.day(), t.hour(), t.minute()),
            (1980, 1, 1, 0, 0)
        );
    }
}
