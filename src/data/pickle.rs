//! Just enough of Python's pickle format to read and write numpy object arrays of numeric arrays —
//! the payload of an `|O` `.npy` member such as Monodepth2's `gt_depths.npz` (spec §6.3).
//!
//! How numpy pickles an array (`ndarray.__reduce__`): `numpy.core.multiarray._reconstruct(ndarray,
//! (0,), b'b')` followed by `BUILD` with the state `(1, shape, dtype, is_fortran, data)`, where
//! `dtype` is `numpy.dtype('f4', False, True)` + `BUILD (3, '<', None, None, None, -1, -1, 0)` and
//! `data` is the raw bytes (protocol ≥ 3), a latin-1 `str`/`_codecs.encode(…, 'latin1')` (protocol 2),
//! or, for object arrays, a list of the element objects.
//!
//! The reader is a small stack machine over protocols 2–5 (no out-of-band buffers); anything outside
//! this subset is reported as an error, never a panic. It runs no code: a `GLOBAL` is only a name,
//! and each caller passes the [`Rules`] it accepts — an allow-list of globals (anything else is an
//! error naming it) and whether persistent ids are allowed (PyTorch's `torch.save` uses them for
//! tensor storages; [`crate::data::pth`] interprets the parsed value). The parsed value is checked to nest at most
//! [`MAX_DEPTH`] levels (and to have no cycles) before anything walks it, and it is dropped
//! iteratively, so a hostile stream cannot overflow the stack. The writer emits protocol 3, which
//! `np.load(..., allow_pickle=True)` reads on numpy 1.x and 2.x.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;

use crate::data::npy::{NpyArray, NpyData, decode_numeric};

/// The deepest nesting of containers and objects accepted. A numpy object array of arrays nests
/// about a dozen levels; the limit bounds every recursive walk of the parsed value.
pub const MAX_DEPTH: usize = 64;

/// What a caller of the reader accepts.
pub(crate) struct Rules {
    /// `(module, name)` of every global the stream may name.
    pub globals: &'static [(&'static str, &'static str)],
    /// Whether `BINPERSID` is accepted (the pid is kept as [`Py::Persistent`]).
    pub persistent_ids: bool,
}

/// The globals a pickled numpy array names (numpy 1.x and 2.x module paths).
const NUMPY_RULES: Rules = Rules {
    globals: &[
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("_codecs", "encode"),
    ],
    persistent_ids: false,
};

/// A parsed pickle value. Nothing is executed: `REDUCE` / `NEWOBJ` record the callable and its
/// arguments, except `collections.OrderedDict()`, which becomes a [`Py::Dict`].
#[derive(Debug)]
pub(crate) enum Py {
    None,
    Bool(bool),
    Int(i64),
    Float(#[allow(dead_code)] f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Rc<Py>>),
    List(RefCell<Vec<Rc<Py>>>),
    Dict(RefCell<Vec<(Rc<Py>, Rc<Py>)>>),
    Global(String, String),
    /// Result of `REDUCE` / `NEWOBJ`: callable, args and the `BUILD` state.
    Object {
        func: Rc<Py>,
        args: Rc<Py>,
        state: RefCell<Option<Rc<Py>>>,
    },
    /// `BINPERSID`: the persistent id object, resolved by the caller.
    Persistent(Rc<Py>),
}

impl Py {
    /// The values this one holds directly.
    fn children(&self) -> Vec<Rc<Py>> {
        match self {
            Py::Tuple(v) => v.clone(),
            Py::List(v) => v.borrow().clone(),
            Py::Dict(d) => d
                .borrow()
                .iter()
                .flat_map(|(k, v)| [k.clone(), v.clone()])
                .collect(),
            Py::Object { func, args, state } => {
                let mut c = vec![func.clone(), args.clone()];
                c.extend(state.borrow().clone());
                c
            }
            Py::Persistent(p) => vec![p.clone()],
            _ => Vec::new(),
        }
    }

    /// Moves the values this one holds into `out`, leaving it without children.
    fn take_children(&mut self, out: &mut Vec<Rc<Py>>) {
        match self {
            Py::Tuple(v) => out.append(v),
            Py::List(v) => out.append(v.get_mut()),
            Py::Dict(d) => out.extend(d.get_mut().drain(..).flat_map(|(k, v)| [k, v])),
            Py::Object { func, args, state } => {
                let none = || Rc::new(Py::None);
                out.push(std::mem::replace(func, none()));
                out.push(std::mem::replace(args, none()));
                out.extend(state.get_mut().take());
            }
            Py::Persistent(p) => out.push(std::mem::replace(p, Rc::new(Py::None))),
            _ => {}
        }
    }
}

impl Drop for Py {
    /// Iterative, so that a deeply nested value (even one rejected by the depth check) is freed
    /// without one stack frame per level.
    fn drop(&mut self) {
        let mut pending = Vec::new();
        self.take_children(&mut pending);
        while let Some(rc) = pending.pop() {
            if let Ok(mut inner) = Rc::try_unwrap(rc) {
                inner.take_children(&mut pending);
            }
        }
    }
}

/// Fails if `root` nests deeper than [`MAX_DEPTH`] or contains itself. Shared values (memo `GET`)
/// are measured once, so the walk is linear in the number of distinct values.
fn check_depth(root: &Rc<Py>) -> Result<(), String> {
    fn depth(
        o: &Rc<Py>,
        level: usize,
        seen: &mut std::collections::HashMap<*const Py, usize>,
    ) -> Result<usize, String> {
        if level > MAX_DEPTH {
            return Err(format!(
                "pickle nests deeper than {MAX_DEPTH} levels (or contains itself); numpy arrays \
                 never do"
            ));
        }
        if let Some(&d) = seen.get(&Rc::as_ptr(o)) {
            return Ok(d);
        }
        let mut d = 0;
        for c in o.children() {
            d = d.max(1 + depth(&c, level + 1, seen)?);
        }
        seen.insert(Rc::as_ptr(o), d);
        Ok(d)
    }
    depth(root, 0, &mut Default::default()).map(|_| ())
}

struct Reader<'a> {
    b: &'a [u8],
    p: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let s = self
            .p
            .checked_add(n)
            .and_then(|end| self.b.get(self.p..end))
            .ok_or("truncated pickle stream")?;
        self.p += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, String> {
        let s = self.take(2)?;
        Ok(u16::from_le_bytes([s[0], s[1]]))
    }
    fn u32(&mut self) -> Result<u32, String> {
        let s = self.take(4)?;
        Ok(u32::from_le_bytes(s.try_into().unwrap()))
    }
    fn u64(&mut self) -> Result<u64, String> {
        let s = self.take(8)?;
        Ok(u64::from_le_bytes(s.try_into().unwrap()))
    }
    fn line(&mut self) -> Result<String, String> {
        let rest = &self.b[self.p.min(self.b.len())..];
        let n = rest
            .iter()
            .position(|&c| c == b'\n')
            .ok_or("truncated pickle line")?;
        self.p += n + 1;
        Ok(String::from_utf8_lossy(&rest[..n]).into_owned())
    }
}

/// Parses one pickle (up to its `STOP`) under `rules` and checks its nesting ([`MAX_DEPTH`]).
pub(crate) fn load(b: &[u8], rules: &Rules) -> Result<Rc<Py>, String> {
    load_prefix(b, rules).map(|(o, _)| o)
}

/// As [`load`] for a pickle at the start of `b` that may be followed by other data; also returns
/// the number of bytes it took (through its `STOP`).
pub(crate) fn load_prefix(b: &[u8], rules: &Rules) -> Result<(Rc<Py>, usize), String> {
    let (o, end) = parse(b, rules)?;
    check_depth(&o)?;
    Ok((o, end))
}

/// Fails unless `rules` allow the global `m.n`.
fn allow(rules: &Rules, m: &str, n: &str, at: usize) -> Result<Rc<Py>, String> {
    if rules.globals.iter().any(|&(am, an)| am == m && an == n) {
        return Ok(Rc::new(Py::Global(m.to_string(), n.to_string())));
    }
    let list: Vec<String> = rules
        .globals
        .iter()
        .map(|(m, n)| format!("{m}.{n}"))
        .collect();
    Err(format!(
        "pickle names the global `{m}.{n}` (byte {at}), which is not allowed: this reader runs no \
         code and accepts only {}",
        list.join(", ")
    ))
}

fn parse(b: &[u8], rules: &Rules) -> Result<(Rc<Py>, usize), String> {
    let mut r = Reader { b, p: 0 };
    let mut stack: Vec<Rc<Py>> = Vec::new();
    let mut marks: Vec<usize> = Vec::new();
    let mut memo: BTreeMap<u64, Rc<Py>> = BTreeMap::new();
    fn pop(s: &mut Vec<Rc<Py>>) -> Result<Rc<Py>, String> {
        s.pop().ok_or_else(|| "pickle stack underflow".to_string())
    }
    fn pop_mark(s: &mut Vec<Rc<Py>>, m: &mut Vec<usize>) -> Result<Vec<Rc<Py>>, String> {
        let at = m.pop().ok_or("pickle: no MARK")?;
        if at > s.len() {
            return Err("pickle: MARK beyond stack".into());
        }
        Ok(s.split_off(at))
    }
    loop {
        let op = r.u8()?;
        match op {
            0x80 => {
                let v = r.u8()?;
                if v > 5 {
                    return Err(format!("unsupported pickle protocol {v}"));
                }
            }
            0x95 => {
                r.u64()?; // FRAME length: frames are inline, nothing to do
            }
            b'.' => return Ok((pop(&mut stack)?, r.p)),
            b'(' => marks.push(stack.len()),
            b'N' => stack.push(Rc::new(Py::None)),
            0x88 => stack.push(Rc::new(Py::Bool(true))),
            0x89 => stack.push(Rc::new(Py::Bool(false))),
            b'K' => {
                let v = r.u8()? as i64;
                stack.push(Rc::new(Py::Int(v)))
            }
            b'M' => {
                let v = r.u16()? as i64;
                stack.push(Rc::new(Py::Int(v)))
            }
            b'J' => {
                let v = r.u32()? as i32 as i64;
                stack.push(Rc::new(Py::Int(v)))
            }
            0x8a => {
                let n = r.u8()? as usize;
                let s = r.take(n)?;
                if n > 8 {
                    return Err("pickle: LONG1 wider than 64 bits".into());
                }
                let mut v: i64 = 0;
                for (i, &x) in s.iter().enumerate() {
                    v |= (x as i64) << (8 * i);
                }
                if n > 0 && n < 8 && s[n - 1] & 0x80 != 0 {
                    v -= 1i64 << (8 * n);
                }
                stack.push(Rc::new(Py::Int(v)))
            }
            b'I' => {
                let l = r.line()?;
                let v = match l.as_str() {
                    "01" => Py::Bool(true),
                    "00" => Py::Bool(false),
                    t => Py::Int(t.parse().map_err(|_| format!("pickle: bad INT {t:?}"))?),
                };
                stack.push(Rc::new(v))
            }
            b'G' => {
                let s = r.take(8)?;
                stack.push(Rc::new(Py::Float(f64::from_be_bytes(
                    s.try_into().unwrap(),
                ))))
            }
            b'X' | 0x8c | 0x8d => {
                let n = match op {
                    b'X' => r.u32()? as usize,
                    0x8c => r.u8()? as usize,
                    _ => r.u64()? as usize,
                };
                let s = r.take(n)?;
                stack.push(Rc::new(Py::Str(String::from_utf8_lossy(s).into_owned())))
            }
            // Python 2 byte strings: keep the bytes (numpy data read with encoding='latin1').
            b'U' | b'T' | b'C' | b'B' | 0x8e => {
                let n = match op {
                    b'U' | b'C' => r.u8()? as usize,
                    b'T' | b'B' => r.u32()? as usize,
                    _ => r.u64()? as usize,
                };
                stack.push(Rc::new(Py::Bytes(r.take(n)?.to_vec())))
            }
            b')' => stack.push(Rc::new(Py::Tuple(vec![]))),
            0x85..=0x87 => {
                let n = (op - 0x84) as usize;
                if stack.len() < n {
                    return Err("pickle stack underflow".into());
                }
                let items = stack.split_off(stack.len() - n);
                stack.push(Rc::new(Py::Tuple(items)))
            }
            b't' => {
                let items = pop_mark(&mut stack, &mut marks)?;
                stack.push(Rc::new(Py::Tuple(items)))
            }
            b']' => stack.push(Rc::new(Py::List(RefCell::new(vec![])))),
            b'l' => {
                let items = pop_mark(&mut stack, &mut marks)?;
                stack.push(Rc::new(Py::List(RefCell::new(items))))
            }
            b'a' | b'e' => {
                let items = if op == b'a' {
                    vec![pop(&mut stack)?]
                } else {
                    pop_mark(&mut stack, &mut marks)?
                };
                match stack.last().map(|t| &**t) {
                    Some(Py::List(l)) => l.borrow_mut().extend(items),
                    _ => return Err("pickle: APPEND to a non-list".into()),
                }
            }
            b'}' => stack.push(Rc::new(Py::Dict(RefCell::new(vec![])))),
            b's' | b'u' => {
                let items = if op == b's' {
                    let v = pop(&mut stack)?;
                    let k = pop(&mut stack)?;
                    vec![k, v]
                } else {
                    pop_mark(&mut stack, &mut marks)?
                };
                match stack.last().map(|t| &**t) {
                    Some(Py::Dict(d)) => {
                        let mut d = d.borrow_mut();
                        for kv in items.chunks(2) {
                            if let [k, v] = kv {
                                d.push((k.clone(), v.clone()));
                            }
                        }
                    }
                    _ => return Err("pickle: SETITEM on a non-dict".into()),
                }
            }
            b'c' => {
                let at = r.p - 1;
                let m = r.line()?;
                let n = r.line()?;
                stack.push(allow(rules, &m, &n, at)?)
            }
            0x93 => {
                let n = pop(&mut stack)?;
                let m = pop(&mut stack)?;
                match (&*m, &*n) {
                    (Py::Str(m), Py::Str(n)) => stack.push(allow(rules, m, n, r.p - 1)?),
                    _ => return Err("pickle: STACK_GLOBAL needs two strings".into()),
                }
            }
            b'Q' if rules.persistent_ids => {
                let pid = pop(&mut stack)?;
                stack.push(Rc::new(Py::Persistent(pid)))
            }
            b'R' | 0x81 => {
                let args = pop(&mut stack)?;
                let func = pop(&mut stack)?;
                let ordered_dict = matches!((&*func, &*args),
                    (Py::Global(m, n), Py::Tuple(a)) if m == "collections" && n == "OrderedDict" && a.is_empty());
                stack.push(Rc::new(if ordered_dict {
                    Py::Dict(RefCell::new(vec![]))
                } else {
                    Py::Object {
                        func,
                        args,
                        state: RefCell::new(None),
                    }
                }))
            }
            b'b' => {
                let st = pop(&mut stack)?;
                match stack.last().map(|t| &**t) {
                    Some(Py::Object { state, .. }) => *state.borrow_mut() = Some(st),
                    // An OrderedDict's instance attributes (a state dict's `_metadata`: module
                    // versions), which no reader here needs.
                    Some(Py::Dict(_)) => {}
                    _ => return Err("pickle: BUILD on a non-object".into()),
                }
            }
            b'q' | b'r' | 0x94 => {
                let k = match op {
                    b'q' => r.u8()? as u64,
                    b'r' => r.u32()? as u64,
                    _ => memo.len() as u64,
                };
                let top = stack.last().ok_or("pickle: PUT on empty stack")?.clone();
                memo.insert(k, top);
            }
            b'h' | b'j' => {
                let k = if op == b'h' {
                    r.u8()? as u64
                } else {
                    r.u32()? as u64
                };
                let v = memo.get(&k).ok_or(format!("pickle: memo {k} unset"))?;
                stack.push(v.clone())
            }
            b'0' => {
                pop(&mut stack)?;
            }
            b'2' => {
                let t = stack.last().ok_or("pickle: DUP on empty stack")?.clone();
                stack.push(t)
            }
            _ => {
                return Err(format!(
                    "unsupported pickle opcode 0x{op:02x} at byte {}",
                    r.p - 1
                ));
            }
        }
    }
}

pub(crate) fn as_int(o: &Py) -> Option<i64> {
    match o {
        Py::Int(v) => Some(*v),
        Py::Bool(b) => Some(*b as i64),
        _ => None,
    }
}

pub(crate) fn as_str(o: &Py) -> Option<String> {
    match o {
        Py::Str(s) => Some(s.clone()),
        Py::Bytes(b) => Some(b.iter().map(|&c| c as char).collect()),
        _ => None,
    }
}

fn as_bytes(o: &Py) -> Option<Vec<u8>> {
    match o {
        Py::Bytes(b) => Some(b.clone()),
        Py::Str(s) => Some(s.chars().map(|c| c as u32 as u8).collect()),
        // Protocol 2 from Python 3: _codecs.encode(text, 'latin1').
        Py::Object { func, args, .. } => match (&**func, &**args) {
            (Py::Global(m, n), Py::Tuple(a)) if m == "_codecs" && n == "encode" => {
                a.first().and_then(|s| as_bytes(s))
            }
            _ => None,
        },
        _ => None,
    }
}

/// The numpy dtype string (e.g. `<f4`, `|O`) of a pickled `numpy.dtype`.
fn dtype_descr(o: &Py) -> Result<String, String> {
    let Py::Object { func, args, state } = o else {
        return Err("expected a numpy.dtype object".into());
    };
    match &**func {
        Py::Global(_, n) if n == "dtype" => {}
        _ => return Err("expected a numpy.dtype object".into()),
    }
    let Py::Tuple(a) = &**args else {
        return Err("numpy.dtype: args are not a tuple".into());
    };
    let kind = a
        .first()
        .and_then(|x| as_str(x))
        .ok_or("numpy.dtype: no type string")?;
    let order = match &*state.borrow() {
        Some(s) => match &**s {
            Py::Tuple(t) => t.get(1).and_then(|x| as_str(x)).unwrap_or("|".into()),
            _ => "|".into(),
        },
        None => "|".into(),
    };
    Ok(if kind.starts_with('O') {
        "|O".into()
    } else {
        format!("{order}{kind}")
    })
}

fn to_ndarray(o: &Py, depth: usize) -> Result<NpyArray, String> {
    if depth > 8 {
        return Err("object arrays nested too deeply".into());
    }
    let Py::Object { func, state, .. } = o else {
        return Err("expected a numpy.ndarray object".into());
    };
    match &**func {
        Py::Global(m, n) if n == "_reconstruct" && m.ends_with("multiarray") => {}
        Py::Global(m, n) => return Err(format!("unexpected object {m}.{n}, not an ndarray")),
        _ => return Err("expected a numpy.ndarray object".into()),
    }
    let st = state.borrow();
    let Some(st) = st.as_ref() else {
        return Err("ndarray without state".into());
    };
    let Py::Tuple(t) = &**st else {
        return Err("ndarray state is not a tuple".into());
    };
    // (version, shape, dtype, is_fortran, data) or the older 4-tuple without version.
    let t = if t.len() == 5 { &t[1..] } else { &t[..] };
    if t.len() != 4 {
        return Err(format!("ndarray state has {} fields", t.len()));
    }
    let Py::Tuple(dims) = &*t[0] else {
        return Err("ndarray shape is not a tuple".into());
    };
    let shape: Vec<usize> = dims
        .iter()
        .map(|d| as_int(d).filter(|&v| v >= 0).map(|v| v as usize))
        .collect::<Option<_>>()
        .ok_or("ndarray shape has a non-integer")?;
    let descr = dtype_descr(&t[1])?;
    if as_int(&t[2]).unwrap_or(0) != 0 && shape.iter().filter(|&&d| d > 1).count() > 1 {
        return Err("Fortran-ordered arrays are not supported".into());
    }
    if descr == "|O" {
        let Py::List(items) = &*t[3] else {
            return Err("object array data is not a list".into());
        };
        let items = items.borrow();
        let n = crate::data::npy::element_count(&shape)
            .ok_or_else(|| format!("object array shape {shape:?} overflows"))?;
        if items.len() != n {
            return Err(format!(
                "object array of shape {shape:?} holds {} items",
                items.len()
            ));
        }
        let arrays = items
            .iter()
            .map(|x| to_ndarray(x, depth + 1))
            .collect::<Result<Vec<_>, _>>()?;
        return Ok(NpyArray {
            shape,
            data: NpyData::Object(arrays),
        });
    }
    let bytes = as_bytes(&t[3]).ok_or("ndarray data is not bytes")?;
    decode_numeric(&descr, &shape, &bytes, "pickled ndarray")
}

/// Reads a pickled numpy array (the body of an `|O` `.npy` file).
pub fn load_ndarray(b: &[u8]) -> Result<NpyArray, String> {
    let o = load(b, &NUMPY_RULES)?;
    to_ndarray(&o, 0)
}

// ------------------------------------------------------------------ writer (protocol 3)

struct Writer {
    out: Vec<u8>,
}

impl Writer {
    fn global(&mut self, m: &str, n: &str) {
        self.out.push(b'c');
        self.out.extend_from_slice(m.as_bytes());
        self.out.push(b'\n');
        self.out.extend_from_slice(n.as_bytes());
        self.out.push(b'\n');
    }
    fn int(&mut self, v: i64) {
        if (0..256).contains(&v) {
            self.out.push(b'K');
            self.out.push(v as u8);
        } else if (0..65536).contains(&v) {
            self.out.push(b'M');
            self.out.extend_from_slice(&(v as u16).to_le_bytes());
        } else if i32::try_from(v).is_ok() {
            self.out.push(b'J');
            self.out.extend_from_slice(&(v as i32).to_le_bytes());
        } else {
            self.out.push(0x8a);
            self.out.push(8);
            self.out.extend_from_slice(&v.to_le_bytes());
        }
    }
    fn str(&mut self, s: &str) {
        self.out.push(b'X');
        self.out.extend_from_slice(&(s.len() as u32).to_le_bytes());
        self.out.extend_from_slice(s.as_bytes());
    }
    fn bytes(&mut self, b: &[u8]) {
        if b.len() < 256 {
            self.out.push(b'C');
            self.out.push(b.len() as u8);
        } else {
            self.out.push(b'B');
            self.out.extend_from_slice(&(b.len() as u32).to_le_bytes());
        }
        self.out.extend_from_slice(b);
    }
    fn dtype(&mut self, descr: &str) {
        let (order, kind) = descr.split_at(1);
        let kind = if kind == "O" { "O8" } else { kind };
        self.global("numpy", "dtype");
        self.str(kind);
        self.out.push(0x89); // False
        self.out.push(0x88); // True
        self.out.push(0x87); // TUPLE3
        self.out.push(b'R');
        self.out.push(b'(');
        self.int(3);
        self.str(order);
        self.out.extend_from_slice(b"NNN");
        self.int(-1);
        self.int(-1);
        self.int(if kind == "O8" { 63 } else { 0 });
        self.out.push(b't');
        self.out.push(b'b');
    }
    fn ndarray(&mut self, a: &NpyArray) {
        self.global("numpy.core.multiarray", "_reconstruct");
        self.global("numpy", "ndarray");
        self.int(0);
        self.out.push(0x85); // (0,)
        self.bytes(b"b");
        self.out.push(0x87);
        self.out.push(b'R');
        self.out.push(b'(');
        self.int(1);
        self.out.push(b'(');
        for &d in &a.shape {
            self.int(d as i64);
        }
        self.out.push(b't');
        self.dtype(a.descr());
        self.out.push(0x89); // not Fortran
        match &a.data {
            NpyData::Object(items) => {
                self.out.push(b']');
                self.out.push(b'(');
                for it in items {
                    self.ndarray(it);
                }
                self.out.push(b'e');
            }
            _ => {
                let raw = a.raw_le_bytes().expect("numeric array");
                self.bytes(&raw);
            }
        }
        self.out.push(b't');
        self.out.push(b'b');
    }
}

/// Pickles a numpy array (protocol 3; object arrays recursively).
pub fn dump_ndarray(a: &NpyArray) -> Vec<u8> {
    let mut w = Writer { out: vec![0x80, 3] };
    w.ndarray(a);
    w.out.push(b'.');
    w.out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn object_array_roundtrip() {
        let a = NpyArray::object(vec![
            NpyArray::f32(&[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.5]),
            NpyArray::f32(&[1, 2], vec![0.0, 80.0]),
        ]);
        let b = dump_ndarray(&a);
        assert_eq!(load_ndarray(&b).unwrap(), a);
    }

    /// A protocol-2 stream as Python 3's pickle writes an ndarray (globals with memo PUTs,
    /// `_codecs.encode` for the bytes), hand-assembled.
    #[test]
    fn reads_protocol2_codecs_bytes() {
        let mut b = vec![0x80, 2];
        b.extend_from_slice(b"cnumpy.core.multiarray\n_reconstruct\nq\x00");
        b.extend_from_slice(b"cnumpy\nndarray\nq\x01K\x00\x85q\x02");
        b.extend_from_slice(
            b"c_codecs\nencode\nq\x03X\x01\x00\x00\x00bX\x06\x00\x00\x00latin1\x86R",
        );
        b.extend_from_slice(
            b"\x87Rq\x04(K\x01K\x02\x85cnumpy\ndtype\nX\x02\x00\x00\x00u1\x89\x88\x87R",
        );
        b.extend_from_slice(
            b"(K\x03X\x01\x00\x00\x00|NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tb\x89",
        );
        b.extend_from_slice(b"h\x03X\x03\x00\x00\x00\x07\xc3\xbfX\x06\x00\x00\x00latin1\x86Rtb.");
        // Data is the latin-1 encoding of "\x07\xff" (UTF-8 bytes 07 C3 BF).
        let a = load_ndarray(&b).unwrap();
        assert_eq!(a.shape, vec![2]);
        assert_eq!(a.data, NpyData::U8(vec![7, 255]));
    }

    #[test]
    fn garbage_is_an_error() {
        assert!(load_ndarray(b"\x80\x03K\x01.").is_err());
        assert!(load_ndarray(b"\x80\x03").is_err());
        assert!(load_ndarray(b"\x80\x03\xff").is_err());
    }

    /// Deep nesting and self-reference are errors, not stack overflows (in the walk or the drop).
    #[test]
    fn deep_and_cyclic_pickles_are_errors() {
        let b = [&[0x80, 3][..], &[b']'; 200_000], &[b'a'; 200_000 - 1], b"."].concat();
        let e = load_ndarray(&b).unwrap_err();
        assert!(e.contains("deeper"), "{e}");
        // A list appended to itself.
        let e = load_ndarray(b"\x80\x03]\x94h\x00a.").unwrap_err();
        assert!(e.contains("contains itself"), "{e}");
        let deep_tuples: Vec<u8> = [&[0x80u8, 3][..], b")", &[0x85; 100_000], b"."].concat();
        assert!(load_ndarray(&deep_tuples).is_err());
    }
}
