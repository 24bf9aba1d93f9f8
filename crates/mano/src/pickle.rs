//! A minimal, safe Python pickle reader: the subset that MANO model files and numpy's object
//! arrays (GRAB's `.npz` entries) use.
//!
//! The official `MANO_{RIGHT,LEFT}.pkl` are Python 2 pickles (protocol 2, strings in latin-1)
//! of a dict holding numpy arrays, one chumpy object (`shapedirs`, a `reordering.Select` over a
//! `ch.Ch`) and a scipy CSC matrix. This reader runs the pickle machine on a value arena, never
//! executes anything, and turns the known constructors (`numpy.core.multiarray._reconstruct`,
//! `numpy.dtype`, `_codecs.encode`, `copy_reg._reconstructor`) into plain values; chumpy's
//! `Ch` and `Select` are evaluated by [`Pickle::dense`]. Any other opcode is an
//! [`Error::UnsupportedOpcode`]; a truncated or inconsistent stream is an [`Error::Pickle`],
//! both with the byte offset.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Index of a value in the arena.
pub type Id = usize;

/// A value of the pickle machine. Containers refer to other values by [`Id`], so that objects
/// shared through the memo stay shared when they are filled in later (as pickles do).
#[derive(Debug, Clone, PartialEq)]
pub enum Obj {
    /// `None`.
    None,
    /// `True` / `False`.
    Bool(bool),
    /// An integer that fits 64 bits.
    Int(i64),
    /// A float.
    Float(f64),
    /// A text string (Python 2 `str` decoded as latin-1, or Python 3 `str`).
    Str(String),
    /// A byte string.
    Bytes(Vec<u8>),
    /// A tuple.
    Tuple(Vec<Id>),
    /// A list.
    List(Vec<Id>),
    /// A dict, entries in insertion order.
    Dict(Vec<(Id, Id)>),
    /// A class or function reference (`GLOBAL`).
    Global(String, String),
    /// The result of calling `callable(*args)`, with the state `BUILD` gave it.
    Instance {
        /// The callable (a [`Obj::Global`]).
        callable: Id,
        /// Its arguments.
        args: Vec<Id>,
        /// The `BUILD` state.
        state: Option<Id>,
    },
}

/// The arena and the root value of a loaded pickle.
///
/// # Example
/// ```
/// use flowhoi_mano::pickle::{Obj, Pickle};
/// // pickle.dumps({'a': 1.5}, protocol=2)
/// let bytes = b"\x80\x02}q\x00X\x01\x00\x00\x00aq\x01G?\xf8\x00\x00\x00\x00\x00\x00s.";
/// let p = Pickle::parse(std::path::Path::new("x.pkl"), bytes)?;
/// let d = p.str_dict(p.root()).unwrap();
/// assert_eq!(d[0].0, "a");
/// assert_eq!(p.get(d[0].1), &Obj::Float(1.5));
/// # Ok::<(), flowhoi_mano::Error>(())
/// ```
#[derive(Debug)]
pub struct Pickle {
    path: PathBuf,
    objs: Vec<Obj>,
    root: Id,
}

struct Reader<'a> {
    path: &'a Path,
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn err(&self, reason: impl Into<String>) -> Error {
        Error::Pickle {
            path: self.path.to_path_buf(),
            offset: self.pos,
            reason: reason.into(),
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        match end {
            Some(end) => {
                let s = &self.data[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(self.err(format!("truncated: wanted {n} more bytes"))),
        }
    }

    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    fn u32(&mut self) -> Result<u32> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Result<u64> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn len_u32(&mut self) -> Result<usize> {
        Ok(self.u32()? as usize)
    }

    fn len_u64(&mut self) -> Result<usize> {
        usize::try_from(self.u64()?).map_err(|_| self.err("length does not fit in memory"))
    }

    fn line(&mut self) -> Result<&'a str> {
        let rest = &self.data[self.pos..];
        let n = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| self.err("unterminated line"))?;
        let line = self.take(n + 1)?;
        std::str::from_utf8(&line[..n]).map_err(|_| self.err("line is not UTF-8"))
    }
}

fn latin1(bytes: &[u8]) -> String {
    bytes.iter().map(|&b| char::from(b)).collect()
}

fn int_from_le_signed(bytes: &[u8]) -> Option<i64> {
    if bytes.is_empty() {
        return Some(0);
    }
    if bytes.len() > 8 {
        // Accept longer encodings only when they are sign extensions.
        let (lo, hi) = bytes.split_at(8);
        let fill = if lo[7] & 0x80 != 0 { 0xff } else { 0 };
        if hi.iter().any(|&b| b != fill) {
            return None;
        }
        return int_from_le_signed(lo);
    }
    let mut a = if bytes[bytes.len() - 1] & 0x80 != 0 {
        [0xffu8; 8]
    } else {
        [0u8; 8]
    };
    a[..bytes.len()].copy_from_slice(bytes);
    Some(i64::from_le_bytes(a))
}

impl Pickle {
    /// Runs the pickle in `data` (read from `path`, which only names errors).
    ///
    /// # Errors
    /// [`Error::UnsupportedOpcode`] for an opcode outside the supported subset,
    /// [`Error::Pickle`] for a truncated or inconsistent stream, both with the byte offset.
    pub fn parse(path: &Path, data: &[u8]) -> Result<Pickle> {
        let mut r = Reader { path, data, pos: 0 };
        let mut objs: Vec<Obj> = Vec::new();
        let mut stack: Vec<Id> = Vec::new();
        let mut marks: Vec<usize> = Vec::new();
        let mut memo: HashMap<u64, Id> = HashMap::new();

        macro_rules! push {
            ($o:expr) => {{
                objs.push($o);
                stack.push(objs.len() - 1);
            }};
        }
        loop {
            let at = r.pos;
            let op = r.u8()?;
            let underflow = |r: &Reader<'_>| Error::Pickle {
                path: r.path.to_path_buf(),
                offset: at,
                reason: format!("stack underflow at opcode 0x{op:02x}"),
            };
            match op {
                0x80 => {
                    let proto = r.u8()?;
                    if proto > 5 {
                        return Err(r.err(format!("unknown protocol {proto}")));
                    }
                }
                0x95 => {
                    r.u64()?; // FRAME: a size hint
                }
                b'.' => break,
                b'(' => marks.push(stack.len()),
                b'0' => {
                    stack.pop().ok_or_else(|| underflow(&r))?;
                }
                b'1' => {
                    let m = marks
                        .pop()
                        .filter(|&m| m <= stack.len())
                        .ok_or_else(|| underflow(&r))?;
                    stack.truncate(m);
                }
                b'2' => {
                    let top = *stack.last().ok_or_else(|| underflow(&r))?;
                    stack.push(top);
                }
                b'N' => push!(Obj::None),
                0x88 => push!(Obj::Bool(true)),
                0x89 => push!(Obj::Bool(false)),
                b'I' => {
                    let l = r.line()?;
                    let o = match l {
                        "00" => Obj::Bool(false),
                        "01" => Obj::Bool(true),
                        _ => Obj::Int(l.parse().map_err(|_| r.err(format!("bad INT {l:?}")))?),
                    };
                    push!(o)
                }
                b'L' => {
                    let l = r.line()?;
                    let v = l
                        .trim_end_matches('L')
                        .parse()
                        .map_err(|_| r.err("bad LONG"))?;
                    push!(Obj::Int(v))
                }
                b'J' => {
                    let v = r.u32()? as i32;
                    push!(Obj::Int(i64::from(v)))
                }
                b'K' => {
                    let v = r.u8()?;
                    push!(Obj::Int(i64::from(v)))
                }
                b'M' => {
                    let v = r.u16()?;
                    push!(Obj::Int(i64::from(v)))
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a {
                        usize::from(r.u8()?)
                    } else {
                        r.len_u32()?
                    };
                    let b = r.take(n)?;
                    let v = int_from_le_signed(b).ok_or_else(|| r.err("integer too large"))?;
                    push!(Obj::Int(v))
                }
                b'F' => {
                    let l = r.line()?;
                    push!(Obj::Float(l.parse().map_err(|_| r.err("bad FLOAT"))?))
                }
                b'G' => {
                    let b = r.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    push!(Obj::Float(f64::from_be_bytes(a)))
                }
                b'T' | b'U' => {
                    // Python 2 `str`: decoded as latin-1 (what `encoding='latin1'` does).
                    let n = if op == b'U' {
                        usize::from(r.u8()?)
                    } else {
                        r.len_u32()?
                    };
                    let b = r.take(n)?;
                    push!(Obj::Str(latin1(b)))
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        0x8c => usize::from(r.u8()?),
                        b'X' => r.len_u32()?,
                        _ => r.len_u64()?,
                    };
                    let b = r.take(n)?;
                    let s = std::str::from_utf8(b).map_err(|_| r.err("unicode is not UTF-8"))?;
                    push!(Obj::Str(s.to_string()))
                }
                b'B' | b'C' | 0x8e | 0x96 => {
                    let n = match op {
                        b'C' => usize::from(r.u8()?),
                        b'B' => r.len_u32()?,
                        _ => r.len_u64()?,
                    };
                    let b = r.take(n)?;
                    push!(Obj::Bytes(b.to_vec()))
                }
                b')' => push!(Obj::Tuple(Vec::new())),
                b't' => {
                    let m = marks
                        .pop()
                        .filter(|&m| m <= stack.len())
                        .ok_or_else(|| underflow(&r))?;
                    let items = stack.split_off(m);
                    push!(Obj::Tuple(items))
                }
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    if stack.len() < n {
                        return Err(underflow(&r));
                    }
                    let items = stack.split_off(stack.len() - n);
                    push!(Obj::Tuple(items))
                }
                b']' => push!(Obj::List(Vec::new())),
                b'}' => push!(Obj::Dict(Vec::new())),
                b'l' | b'd' => {
                    let m = marks
                        .pop()
                        .filter(|&m| m <= stack.len())
                        .ok_or_else(|| underflow(&r))?;
                    let items = stack.split_off(m);
                    if op == b'l' {
                        push!(Obj::List(items))
                    } else {
                        if !items.len().is_multiple_of(2) {
                            return Err(r.err("DICT with an odd number of items"));
                        }
                        let pairs = items.chunks_exact(2).map(|c| (c[0], c[1])).collect();
                        push!(Obj::Dict(pairs))
                    }
                }
                b'a' | b'e' => {
                    let items = if op == b'a' {
                        vec![stack.pop().ok_or_else(|| underflow(&r))?]
                    } else {
                        let m = marks
                            .pop()
                            .filter(|&m| m <= stack.len())
                            .ok_or_else(|| underflow(&r))?;
                        stack.split_off(m)
                    };
                    let list = *stack.last().ok_or_else(|| underflow(&r))?;
                    match &mut objs[list] {
                        Obj::List(v) => v.extend(items),
                        _ => return Err(r.err("APPEND to a non-list")),
                    }
                }
                b's' | b'u' => {
                    let items = if op == b's' {
                        if stack.len() < 2 {
                            return Err(underflow(&r));
                        }
                        stack.split_off(stack.len() - 2)
                    } else {
                        let m = marks
                            .pop()
                            .filter(|&m| m <= stack.len())
                            .ok_or_else(|| underflow(&r))?;
                        stack.split_off(m)
                    };
                    if !items.len().is_multiple_of(2) {
                        return Err(r.err("SETITEMS with an odd number of items"));
                    }
                    let dict = *stack.last().ok_or_else(|| underflow(&r))?;
                    match &mut objs[dict] {
                        Obj::Dict(v) => v.extend(items.chunks_exact(2).map(|c| (c[0], c[1]))),
                        _ => return Err(r.err("SETITEM on a non-dict")),
                    }
                }
                b'c' => {
                    let module = r.line()?.to_string();
                    let name = r.line()?.to_string();
                    push!(Obj::Global(module, name))
                }
                0x93 => {
                    let name = stack.pop().ok_or_else(|| underflow(&r))?;
                    let module = stack.pop().ok_or_else(|| underflow(&r))?;
                    match (&objs[module], &objs[name]) {
                        (Obj::Str(m), Obj::Str(n)) => {
                            let g = Obj::Global(m.clone(), n.clone());
                            push!(g)
                        }
                        _ => return Err(r.err("STACK_GLOBAL needs two strings")),
                    }
                }
                b'R' | 0x81 => {
                    let args = stack.pop().ok_or_else(|| underflow(&r))?;
                    let callable = stack.pop().ok_or_else(|| underflow(&r))?;
                    let args = match &objs[args] {
                        Obj::Tuple(a) => a.clone(),
                        _ => return Err(r.err("REDUCE/NEWOBJ arguments are not a tuple")),
                    };
                    if !matches!(objs[callable], Obj::Global(..)) {
                        return Err(r.err("REDUCE/NEWOBJ of something that is not a global"));
                    }
                    push!(Obj::Instance {
                        callable,
                        args,
                        state: None
                    })
                }
                b'b' => {
                    let state = stack.pop().ok_or_else(|| underflow(&r))?;
                    let target = *stack.last().ok_or_else(|| underflow(&r))?;
                    match &mut objs[target] {
                        Obj::Instance { state: s, .. } => *s = Some(state),
                        _ => return Err(r.err("BUILD on a value that is not an object")),
                    }
                }
                b'p' => {
                    let l = r.line()?;
                    let k = l.parse().map_err(|_| r.err("bad PUT index"))?;
                    memo.insert(k, *stack.last().ok_or_else(|| underflow(&r))?);
                }
                b'q' | b'r' => {
                    let k = if op == b'q' {
                        u64::from(r.u8()?)
                    } else {
                        u64::from(r.u32()?)
                    };
                    memo.insert(k, *stack.last().ok_or_else(|| underflow(&r))?);
                }
                0x94 => {
                    let k = memo.len() as u64;
                    memo.insert(k, *stack.last().ok_or_else(|| underflow(&r))?);
                }
                b'g' | b'h' | b'j' => {
                    let k = match op {
                        b'g' => r.line()?.parse().map_err(|_| r.err("bad GET index"))?,
                        b'h' => u64::from(r.u8()?),
                        _ => u64::from(r.u32()?),
                    };
                    let id = *memo
                        .get(&k)
                        .ok_or_else(|| r.err(format!("memo key {k} not set")))?;
                    stack.push(id);
                }
                other => {
                    return Err(Error::UnsupportedOpcode {
                        path: path.to_path_buf(),
                        opcode: other,
                        offset: at,
                    });
                }
            }
        }
        let root = stack.pop().ok_or_else(|| r.err("empty stack at STOP"))?;
        Ok(Pickle {
            path: path.to_path_buf(),
            objs,
            root,
        })
    }

    /// The value with id `id` (ids come from this pickle; another id gives `None`'s value).
    pub fn get(&self, id: Id) -> &Obj {
        self.objs.get(id).unwrap_or(&Obj::None)
    }

    /// The distinct globals (`module.name`) the pickle names, sorted: the classes and
    /// functions it would import.
    pub fn globals(&self) -> Vec<String> {
        let mut g: Vec<String> = self
            .objs
            .iter()
            .filter_map(|o| match o {
                Obj::Global(m, n) => Some(format!("{m}.{n}")),
                _ => None,
            })
            .collect();
        g.sort_unstable();
        g.dedup();
        g
    }

    /// The root value (what `pickle.load` returns).
    pub fn root(&self) -> Id {
        self.root
    }

    /// The file the pickle came from (for messages).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A text string value.
    pub fn str(&self, id: Id) -> Option<&str> {
        match self.get(id) {
            Obj::Str(s) => Some(s),
            _ => None,
        }
    }

    /// The items of a numpy object array (`dtype('O')`, as `np.save` pickles it), in C order.
    pub fn object_array(&self, id: Id) -> Option<Vec<Id>> {
        let (class, _, state) = self.class_of(id)?;
        if !is_reconstruct(&class) {
            return None;
        }
        let Obj::Tuple(st) = self.get(state?) else {
            return None;
        };
        match st.get(4).map(|&i| self.get(i)) {
            Some(Obj::List(items)) => Some(items.clone()),
            _ => None,
        }
    }

    /// The entries of a dict whose keys are strings.
    pub fn str_dict(&self, id: Id) -> Option<Vec<(&str, Id)>> {
        match self.get(id) {
            Obj::Dict(pairs) => pairs
                .iter()
                .map(|&(k, v)| match self.get(k) {
                    Obj::Str(s) => Some((s.as_str(), v)),
                    _ => None,
                })
                .collect(),
            _ => None,
        }
    }

    /// For an object built by `callable(*args)`: the effective class name (`module.name`),
    /// seeing through `copy_reg._reconstructor(cls, base, state)`.
    pub fn class_of(&self, id: Id) -> Option<(String, &[Id], Option<Id>)> {
        let Obj::Instance {
            callable,
            args,
            state,
        } = self.get(id)
        else {
            return None;
        };
        let Obj::Global(m, n) = self.get(*callable) else {
            return None;
        };
        if n == "_reconstructor"
            && (m == "copy_reg" || m == "copyreg")
            && let Some(&cls) = args.first()
            && let Obj::Global(cm, cn) = self.get(cls)
        {
            return Some((format!("{cm}.{cn}"), &args[1..], *state));
        }
        Some((format!("{m}.{n}"), args.as_slice(), *state))
    }
}

/// A dense array decoded from a numpy pickle, in C order, values widened to f64.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    /// The shape.
    pub shape: Vec<usize>,
    /// The values, C order.
    pub data: Vec<f64>,
}

/// Decodes raw numpy array bytes of dtype kind `kind` (`f`, `i`, `u`, `b`) and item size
/// `size` into f64 values (as many as whole items fit); `None` for an unsupported dtype.
///
/// # Example
/// ```
/// let v = flowhoi_mano::pickle::decode_numeric('i', 2, false, &[0xff, 0xfe, 0x00, 0x07]);
/// assert_eq!(v, Some(vec![-2.0, 7.0])); // big-endian int16
/// ```
pub fn decode_numeric(kind: char, size: usize, little: bool, raw: &[u8]) -> Option<Vec<f64>> {
    let word = |c: &[u8]| -> [u8; 8] {
        let mut a = [0u8; 8];
        if little {
            a[..c.len()].copy_from_slice(c);
        } else {
            for (i, b) in c.iter().rev().enumerate() {
                a[i] = *b;
            }
        }
        a
    };
    Some(match (kind, size) {
        ('f', 8) => raw
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(word(c)))
            .collect(),
        ('f', 4) => raw
            .chunks_exact(4)
            .map(|c| {
                let w = word(c);
                f64::from(f32::from_le_bytes([w[0], w[1], w[2], w[3]]))
            })
            .collect(),
        ('i', s @ (1 | 2 | 4 | 8)) => raw
            .chunks_exact(s)
            .map(|c| {
                let v = i64::from_le_bytes(word(c));
                let shift = 64 - 8 * s as u32;
                ((v << shift) >> shift) as f64
            })
            .collect(),
        ('u', s @ (1 | 2 | 4 | 8)) => raw
            .chunks_exact(s)
            .map(|c| u64::from_le_bytes(word(c)) as f64)
            .collect(),
        ('b', 1) => raw.iter().map(|&b| f64::from(u8::from(b != 0))).collect(),
        _ => return None,
    })
}

fn is_reconstruct(class: &str) -> bool {
    matches!(
        class,
        "numpy.core.multiarray._reconstruct" | "numpy._core.multiarray._reconstruct"
    )
}

impl Pickle {
    fn err(&self, key: &str, reason: impl Into<String>) -> Error {
        Error::UnsupportedValue {
            path: self.path.clone(),
            key: key.to_string(),
            reason: reason.into(),
        }
    }

    fn int(&self, id: Id) -> Option<i64> {
        match self.get(id) {
            Obj::Int(v) => Some(*v),
            Obj::Bool(b) => Some(i64::from(*b)),
            _ => None,
        }
    }

    fn raw_bytes(&self, id: Id) -> Option<Vec<u8>> {
        match self.get(id) {
            Obj::Bytes(b) => Some(b.clone()),
            // Python 2 str, decoded as latin-1: map the characters back to bytes.
            Obj::Str(s) => s.chars().map(|c| u8::try_from(u32::from(c)).ok()).collect(),
            Obj::Instance { .. } => {
                // `_codecs.encode(text, 'latin1')`, how Python 3 writes bytes at protocol 2.
                let (class, args, _) = self.class_of(id)?;
                if class != "_codecs.encode" {
                    return None;
                }
                match (self.get(*args.first()?), args.get(1).map(|&a| self.get(a))) {
                    (Obj::Str(s), Some(Obj::Str(enc))) if enc == "latin1" || enc == "latin-1" => {
                        s.chars().map(|c| u8::try_from(u32::from(c)).ok()).collect()
                    }
                    _ => None,
                }
            }
            _ => None,
        }
    }

    /// `(type_char, size, little_endian)` of a `numpy.dtype` object.
    fn dtype(&self, key: &str, id: Id) -> Result<(char, usize, bool)> {
        let (class, args, state) = self
            .class_of(id)
            .ok_or_else(|| self.err(key, "dtype is not an object"))?;
        if class != "numpy.dtype" {
            return Err(self.err(key, format!("expected numpy.dtype, found {class}")));
        }
        let Some(Obj::Str(code)) = args.first().map(|&a| self.get(a)) else {
            return Err(self.err(key, "dtype without a type code"));
        };
        let mut code = code.as_str();
        let mut little = true;
        if let Some(rest) = code.strip_prefix('>') {
            little = false;
            code = rest;
        } else if let Some(rest) = code.strip_prefix(['<', '=', '|']) {
            code = rest;
        }
        if let Some(Obj::Tuple(st)) = state.map(|s| self.get(s))
            && let Some(Obj::Str(order)) = st.get(1).map(|&o| self.get(o))
        {
            little = order != ">";
        }
        let mut chars = code.chars();
        let kind = chars
            .next()
            .ok_or_else(|| self.err(key, "empty dtype code"))?;
        let size: usize = chars
            .as_str()
            .parse()
            .map_err(|_| self.err(key, format!("dtype {code:?}")))?;
        Ok((kind, size, little))
    }

    /// Decodes a numpy array, or a chumpy object the official MANO files hold, into a dense f64
    /// array; `key` names the value in errors.
    ///
    /// chumpy objects are evaluated the way chumpy evaluates them, without running chumpy:
    /// - `chumpy.ch.Ch`: its value `x`;
    /// - `chumpy.reordering.Select` (what indexing a `Ch` gives; the official `shapedirs` is
    ///   one, over a `Ch` with 20 shape components): `a.ravel()[idxs].reshape(preferred_shape)`,
    ///   `a` evaluated recursively.
    ///
    /// # Errors
    /// [`Error::UnsupportedValue`] naming `key` for anything that is not a numeric array, for
    /// any other chumpy class (named), and for a `Select` whose indices or shape do not fit
    /// its operand.
    pub fn dense(&self, key: &str, id: Id) -> Result<Dense> {
        self.dense_at(key, id, 0)
    }

    fn dense_at(&self, key: &str, id: Id, depth: usize) -> Result<Dense> {
        // Chains of chumpy objects are short in real files (Select over Ch); the bound keeps a
        // self-referencing pickle (the memo allows cycles) from recursing without end.
        const MAX_DEPTH: usize = 8;
        if depth > MAX_DEPTH {
            return Err(self.err(
                key,
                format!("chumpy objects nested more than {MAX_DEPTH} deep (or a cycle)"),
            ));
        }
        let (class, _, state) = self
            .class_of(id)
            .ok_or_else(|| self.err(key, format!("not an array: {:?}", self.get(id))))?;
        if !is_reconstruct(&class) {
            return self.chumpy(key, &class, state, depth);
        }
        let state = state.ok_or_else(|| self.err(key, "ndarray without state"))?;
        let Obj::Tuple(st) = self.get(state) else {
            return Err(self.err(key, "ndarray state is not a tuple"));
        };
        if st.len() != 5 {
            return Err(self.err(
                key,
                format!("ndarray state has {} fields, expected 5", st.len()),
            ));
        }
        let shape: Vec<usize> = match self.get(st[1]) {
            Obj::Tuple(dims) => dims
                .iter()
                .map(|&d| self.int(d).and_then(|v| usize::try_from(v).ok()))
                .collect::<Option<_>>()
                .ok_or_else(|| self.err(key, "bad shape"))?,
            _ => return Err(self.err(key, "shape is not a tuple")),
        };
        let (kind, size, little) = self.dtype(key, st[2])?;
        let fortran = self
            .int(st[3])
            .ok_or_else(|| self.err(key, "bad fortran flag"))?
            != 0;
        let raw = self
            .raw_bytes(st[4])
            .ok_or_else(|| self.err(key, "array data is not a byte string"))?;
        let n = shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d))
            .ok_or_else(|| self.err(key, format!("shape {shape:?} overflows")))?;
        if n.checked_mul(size) != Some(raw.len()) {
            return Err(self.err(
                key,
                format!("{} data bytes for {n} values of {size} bytes", raw.len()),
            ));
        }
        let data = decode_numeric(kind, size, little, &raw)
            .ok_or_else(|| self.err(key, format!("unsupported dtype {kind}{size}")))?;
        let data = if fortran {
            flowhoi_hoi_repr::npy::c_order_from_fortran(&shape, &data)
        } else {
            data
        };
        Ok(Dense { shape, data })
    }

    /// The value of a chumpy object (see [`Pickle::dense`]); `state` is its `__dict__`.
    fn chumpy(&self, key: &str, class: &str, state: Option<Id>, depth: usize) -> Result<Dense> {
        let fields = state.and_then(|s| self.str_dict(s));
        let field = |name: &str| -> Result<Id> {
            fields
                .as_ref()
                .and_then(|d| d.iter().find(|(k, _)| *k == name).map(|&(_, v)| v))
                .ok_or_else(|| self.err(key, format!("{class} without `{name}` in its state")))
        };
        match class {
            "chumpy.ch.Ch" => self.dense_at(key, field("x")?, depth + 1),
            "chumpy.reordering.Select" => {
                let a = self.dense_at(key, field("a")?, depth + 1)?;
                let idxs = self.dense_at(key, field("idxs")?, depth + 1)?;
                let shape: Vec<usize> = match self.get(field("preferred_shape")?) {
                    Obj::Tuple(dims) => dims
                        .iter()
                        .map(|&d| self.int(d).and_then(|v| usize::try_from(v).ok()))
                        .collect::<Option<_>>()
                        .ok_or_else(|| self.err(key, "Select: bad preferred_shape"))?,
                    other => {
                        return Err(self.err(
                            key,
                            format!("Select: preferred_shape is not a tuple: {other:?}"),
                        ));
                    }
                };
                let n = shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
                if n != Some(idxs.data.len()) {
                    return Err(self.err(
                        key,
                        format!(
                            "Select: {} indices for preferred_shape {shape:?}",
                            idxs.data.len()
                        ),
                    ));
                }
                let data = idxs
                    .data
                    .iter()
                    .enumerate()
                    .map(|(i, &x)| {
                        let ok = x >= 0.0 && x.fract() == 0.0 && (x as usize) < a.data.len();
                        if ok {
                            Ok(a.data[x as usize])
                        } else {
                            Err(self.err(
                                key,
                                format!(
                                    "Select: index {i} is {x}, outside the {} values of `a`",
                                    a.data.len()
                                ),
                            ))
                        }
                    })
                    .collect::<Result<Vec<f64>>>()?;
                Ok(Dense { shape, data })
            }
            c if c.starts_with("chumpy.") => Err(self.err(
                key,
                format!(
                    "unsupported chumpy object {c}: flowhoi evaluates chumpy.ch.Ch and \
                     chumpy.reordering.Select, what the official MANO files hold"
                ),
            )),
            c => Err(self.err(key, format!("unsupported object {c}"))),
        }
    }

    /// Decodes a scipy sparse matrix in CSC or CSR form into a dense array (anything else as
    /// [`Pickle::dense`]).
    ///
    /// # Errors
    /// As [`Pickle::dense`], and for inconsistent sparse index arrays.
    pub fn sparse_or_dense(&self, key: &str, id: Id) -> Result<Dense> {
        let Some((class, _, state)) = self.class_of(id) else {
            return self.dense(key, id);
        };
        let is_csc = class.ends_with("csc_matrix") || class.ends_with("csc_array");
        let is_csr = class.ends_with("csr_matrix") || class.ends_with("csr_array");
        if !is_csc && !is_csr {
            return self.dense(key, id);
        }
        let d = state
            .and_then(|s| self.str_dict(s))
            .ok_or_else(|| self.err(key, "sparse matrix without a state dict"))?;
        let field = |name: &str| d.iter().find(|(k, _)| *k == name).map(|&(_, v)| v);
        let shape_id =
            field("_shape").ok_or_else(|| self.err(key, "sparse matrix without _shape"))?;
        let shape: Vec<usize> = match self.get(shape_id) {
            Obj::Tuple(dims) if dims.len() == 2 => dims
                .iter()
                .map(|&v| self.int(v).and_then(|x| usize::try_from(x).ok()))
                .collect::<Option<_>>()
                .ok_or_else(|| self.err(key, "bad sparse shape"))?,
            _ => return Err(self.err(key, "sparse _shape is not a pair")),
        };
        let get = |name: &str| -> Result<Vec<f64>> {
            let id = field(name)
                .ok_or_else(|| self.err(key, format!("sparse matrix without {name}")))?;
            Ok(self.dense(key, id)?.data)
        };
        let (indices, indptr, values) = (get("indices")?, get("indptr")?, get("data")?);
        let (rows, cols) = (shape[0], shape[1]);
        // The dense copy is sized by the declared shape, not by the data: bound it, so that a
        // small file cannot ask for terabytes (MANO's J_regressor is 16 × 778).
        const MAX_DENSE: usize = 1 << 24;
        if rows.checked_mul(cols).is_none_or(|n| n > MAX_DENSE) {
            return Err(self.err(
                key,
                format!("sparse shape {rows} × {cols} is over {MAX_DENSE} dense values"),
            ));
        }
        let outer = if is_csc { cols } else { rows };
        if indptr.len() != outer + 1 || indices.len() != values.len() {
            return Err(self.err(key, "inconsistent sparse index arrays"));
        }
        let mut dense = vec![0.0; rows * cols];
        for o in 0..outer {
            let (a, b) = (indptr[o] as usize, indptr[o + 1] as usize);
            if a > b || b > indices.len() {
                return Err(self.err(key, "sparse indptr out of range"));
            }
            for k in a..b {
                let inner = indices[k] as usize;
                let (r, c) = if is_csc { (inner, o) } else { (o, inner) };
                if r >= rows || c >= cols {
                    return Err(self.err(key, "sparse index out of range"));
                }
                dense[r * cols + c] += values[k];
            }
        }
        Ok(Dense { shape, data: dense })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(bytes: &[u8]) -> Result<Pickle> {
        Pickle::parse(Path::new("test.pkl"), bytes)
    }

    /// Found by fuzzing (`fuzz/regressions/mano_pickle/mark_below_stack`): a MARK whose items
    /// were popped before the tuple that closes it made `split_off` panic. Every opcode that
    /// pops a mark (`t l d u e 1`) now refuses one above the stack.
    #[test]
    fn a_mark_above_the_stack_is_an_error_not_a_panic() {
        for closing in [b't', b'l', b'd', b'u', b'e', b'1'] {
            let bytes = [b"\x80\x02}(0".as_slice(), &[closing, b'.']].concat();
            assert!(parse(&bytes).is_err(), "{}", closing as char);
        }
    }

    #[test]
    fn protocol2_dict_of_ints_and_strings() {
        // pickle.dumps({'a': 1, 'b': 'xy'}, protocol=2) in Python 2.
        let p = parse(b"\x80\x02}q\x00(U\x01aq\x01K\x01U\x01bq\x02U\x02xyq\x03u.").unwrap();
        let d = p.str_dict(p.root()).unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(p.get(d[0].1), &Obj::Int(1));
        assert_eq!(p.get(d[1].1), &Obj::Str("xy".into()));
    }

    #[test]
    fn memo_shares_objects_filled_later() {
        // A list memoised while empty, appended to, then fetched again: (l, l) with l = [1, 2].
        let p = parse(b"\x80\x02]q\x00(K\x01K\x02eh\x00\x86.").unwrap();
        let Obj::Tuple(t) = p.get(p.root()) else {
            panic!("not a tuple")
        };
        assert_eq!(t[0], t[1], "one shared object");
        let Obj::List(items) = p.get(t[1]) else {
            panic!("not a list")
        };
        assert_eq!(
            items.iter().map(|&i| p.get(i).clone()).collect::<Vec<_>>(),
            vec![Obj::Int(1), Obj::Int(2)]
        );
    }

    #[test]
    fn errors_carry_offsets() {
        match parse(b"\x80\x02K") {
            Err(Error::Pickle { offset, .. }) => assert_eq!(offset, 3),
            other => panic!("{other:?}"),
        }
        match parse(b"\x80\x02\xff") {
            Err(Error::UnsupportedOpcode {
                opcode: 0xff,
                offset: 2,
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        assert!(matches!(parse(b"0."), Err(Error::Pickle { .. })));
        assert!(matches!(
            parse(b"\x80\x02K\x01\x85R."),
            Err(Error::Pickle { .. })
        ));
    }

    #[test]
    fn long1_is_signed() {
        assert_eq!(int_from_le_signed(&[0xff]), Some(-1));
        assert_eq!(int_from_le_signed(&[0x00, 0x01]), Some(256));
        assert_eq!(int_from_le_signed(&[]), Some(0));
    }
}
