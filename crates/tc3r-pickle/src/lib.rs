//! A restricted unpickler: parses a Python pickle into a [`Value`] tree and
//! never executes anything.
//!
//! Pickles are programs for a small stack machine; `GLOBAL` + `REDUCE` would
//! normally import and call arbitrary Python callables (`os.system`, ...).
//! This parser only *records* such operations as [`Value::Global`],
//! [`Value::Reduce`] and [`Value::Build`] nodes, and refuses any global that the
//! caller did not explicitly allow, so a file can at worst make parsing fail.
//!
//! Supported protocols: 2 to 5 (and protocol-0/1 files that only use the binary
//! opcodes below). Supported opcodes (everything torch state dicts and numpy
//! object arrays use, plus a few harmless neighbours):
//!
//! | group | opcodes |
//! | --- | --- |
//! | framing | `PROTO` `FRAME` `STOP` |
//! | stack | `MARK` `POP` `POP_MARK` `DUP` |
//! | memo | `BINPUT` `LONG_BINPUT` `MEMOIZE` `BINGET` `LONG_BINGET` |
//! | scalars | `NONE` `NEWTRUE` `NEWFALSE` `BININT` `BININT1` `BININT2` `LONG1` `LONG4` `BINFLOAT` |
//! | strings | `BINUNICODE` `SHORT_BINUNICODE` `BINUNICODE8` `BINBYTES` `SHORT_BINBYTES` `BINBYTES8` `BYTEARRAY8` `SHORT_BINSTRING` `BINSTRING` |
//! | containers | `EMPTY_TUPLE` `TUPLE` `TUPLE1` `TUPLE2` `TUPLE3` `EMPTY_LIST` `LIST` `APPEND` `APPENDS` `EMPTY_DICT` `DICT` `SETITEM` `SETITEMS` |
//! | objects (recorded, never run) | `GLOBAL` `STACK_GLOBAL` `REDUCE` `BUILD` `NEWOBJ` `BINPERSID` |
//!
//! Any other opcode (text-mode `INT`/`PUT`/`GET`, `INST`, `OBJ`, `EXT*`,
//! `PERSID`, sets, out-of-band buffers, ...) gives
//! [`PickleError::UnsupportedOpcode`] naming it.
//!
//! `SETITEM(S)` on `collections.OrderedDict()` (torch's top-level state
//! dict) turns that object into a [`Value::Dict`] (insertion order kept); an
//! `OrderedDict()` that is never filled stays a `Reduce` node.
//!
//! # Shared references
//! Python's memo shares objects: a dict can be memoized and filled later
//! (`EMPTY_DICT BINPUT 0 MARK ... SETITEMS`), and `BUILD` mutates its object in
//! place. Internally the parser keeps an arena of nodes so such mutations are
//! seen through every reference; at `STOP` the result is copied out into a
//! plain tree (shared nodes are duplicated, cycles are refused with
//! [`PickleError::Malformed`]).
//!
//! # Resource limits
//! Copying shared nodes out can multiply a small pickle into a huge tree (a 1 MiB
//! string memoized once and referenced 65,000 times). The copy is therefore metered in
//! bytes: every value costs `size_of::<Value>()` plus its payload (string, bytes, big
//! integer, global name), and the whole tree may cost at most
//! [`MATERIALIZE_MIN_BYTES`] or [`MATERIALIZE_BYTES_PER_INPUT_BYTE`] times the pickle's
//! length, whichever is larger; beyond that parsing fails with
//! [`PickleError::Malformed`] ("memo bomb") before the memory is allocated. A pickle
//! without shared references always fits (each value costs at most its opcode bytes
//! times `size_of::<Value>()`). Dict keys are compared in place (never copied per
//! dict), and nesting is limited to 512 levels.
//!
//! # Example: a torch `.pth` reader
//! ```
//! use tc3r_pickle::{parse, Value};
//! // ("a", 1) pickled with protocol 2
//! let bytes = b"\x80\x02X\x01\x00\x00\x00aK\x01\x86q\x00.";
//! let v = parse(bytes, &[]).unwrap();
//! assert_eq!(v, Value::Tuple(vec![Value::Str("a".into()), Value::Int(1)]));
//! // torch: parse(data_pkl, &[("collections", "OrderedDict"),
//! //     ("torch._utils", "_rebuild_tensor_v2"), ("torch", "BFloat16Storage")])
//! // yields Reduce{func: Global(torch._utils._rebuild_tensor_v2),
//! //     args: Tuple[PersId(Tuple[Str("storage"), Global(torch.BFloat16Storage), Str(key), ...]), ...]}
//! ```

use std::collections::HashMap;
use std::fmt;

/// A parsed pickle value. Calls are recorded, not made.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `None`
    None,
    /// `True` / `False`
    Bool(bool),
    /// An integer that fits in i64 (`BININT*`, `LONG1`/`LONG4` up to 8 bytes).
    Int(i64),
    /// A larger integer (`LONG1`/`LONG4`): little-endian two's complement bytes.
    BigInt(Vec<u8>),
    /// `BINFLOAT` (big-endian f64 in the stream).
    Float(f64),
    /// A Python `str`.
    Str(String),
    /// A Python `bytes` (also `bytearray` and protocol-0/1 `BINSTRING`s).
    Bytes(Vec<u8>),
    Tuple(Vec<Value>),
    List(Vec<Value>),
    /// A dict, in insertion order (keys may repeat only if the pickle set them twice;
    /// later `SETITEM`s of an equal key replace the value).
    Dict(Vec<(Value, Value)>),
    /// A reference to a module attribute (`GLOBAL` / `STACK_GLOBAL`); only
    /// allowed names can appear.
    Global {
        module: String,
        name: String,
    },
    /// `func(*args)`, recorded. Also produced by `NEWOBJ` (`cls.__new__(cls, *args)`),
    /// with `func` the class.
    Reduce {
        func: Box<Value>,
        args: Box<Value>,
    },
    /// `obj.__setstate__(state)` (or `__dict__` update), recorded.
    Build {
        obj: Box<Value>,
        state: Box<Value>,
    },
    /// A persistent id (`BINPERSID`): the popped id object, left to the caller
    /// to resolve (torch: `('storage', storage_type, key, location, numel)`).
    PersId(Box<Value>),
}

impl Value {
    /// Short name of the variant, for error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) | Value::BigInt(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
            Value::Bytes(_) => "bytes",
            Value::Tuple(_) => "tuple",
            Value::List(_) => "list",
            Value::Dict(_) => "dict",
            Value::Global { .. } => "global",
            Value::Reduce { .. } => "reduce",
            Value::Build { .. } => "build",
            Value::PersId(_) => "persistent id",
        }
    }
    pub fn as_int(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Bool(b) => Some(*b as i64),
            _ => None,
        }
    }
    pub fn as_bool(&self) -> Option<bool> {
        match self {
            Value::Bool(b) => Some(*b),
            Value::Int(0) => Some(false),
            Value::Int(1) => Some(true),
            _ => None,
        }
    }
    pub fn as_float(&self) -> Option<f64> {
        match self {
            Value::Float(f) => Some(*f),
            Value::Int(i) => Some(*i as f64),
            _ => None,
        }
    }
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }
    pub fn as_bytes(&self) -> Option<&[u8]> {
        match self {
            Value::Bytes(b) => Some(b),
            _ => None,
        }
    }
    /// Elements of a tuple or a list.
    pub fn as_seq(&self) -> Option<&[Value]> {
        match self {
            Value::Tuple(v) | Value::List(v) => Some(v),
            _ => None,
        }
    }
    pub fn as_dict(&self) -> Option<&[(Value, Value)]> {
        match self {
            Value::Dict(v) => Some(v),
            _ => None,
        }
    }
    /// `(module, name)` of a global.
    pub fn as_global(&self) -> Option<(&str, &str)> {
        match self {
            Value::Global { module, name } => Some((module, name)),
            _ => None,
        }
    }
    /// True if this is the global `module.name`.
    pub fn is_global(&self, module: &str, name: &str) -> bool {
        self.as_global() == Some((module, name))
    }
    /// Look up a string key in a dict.
    pub fn get(&self, key: &str) -> Option<&Value> {
        self.as_dict()?
            .iter()
            .find(|(k, _)| k.as_str() == Some(key))
            .map(|(_, v)| v)
    }
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fn seq(f: &mut fmt::Formatter<'_>, open: &str, close: &str, v: &[Value]) -> fmt::Result {
            write!(f, "{open}")?;
            for (i, x) in v.iter().enumerate() {
                if i > 0 {
                    write!(f, ", ")?;
                }
                write!(f, "{x}")?;
            }
            if open == "(" && v.len() == 1 {
                write!(f, ",")?;
            }
            write!(f, "{close}")
        }
        match self {
            Value::None => write!(f, "None"),
            Value::Bool(b) => write!(f, "{}", if *b { "True" } else { "False" }),
            Value::Int(i) => write!(f, "{i}"),
            Value::BigInt(b) => write!(f, "<int of {} bytes>", b.len()),
            Value::Float(x) => write!(f, "{x}"),
            Value::Str(s) => write!(f, "{s:?}"),
            Value::Bytes(b) => write!(f, "<{} bytes>", b.len()),
            Value::Tuple(v) => seq(f, "(", ")", v),
            Value::List(v) => seq(f, "[", "]", v),
            Value::Dict(v) => {
                write!(f, "{{")?;
                for (i, (k, x)) in v.iter().enumerate() {
                    if i > 0 {
                        write!(f, ", ")?;
                    }
                    write!(f, "{k}: {x}")?;
                }
                write!(f, "}}")
            }
            Value::Global { module, name } => write!(f, "{module}.{name}"),
            Value::Reduce { func, args } => write!(f, "{func}{args}"),
            Value::Build { obj, state } => write!(f, "{obj}.__setstate__({state})"),
            Value::PersId(v) => write!(f, "persid({v})"),
        }
    }
}

/// Why a pickle was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PickleError {
    #[error("pickle truncated at byte {offset}: {what}")]
    Truncated { offset: usize, what: &'static str },
    #[error("unsupported pickle opcode {name} (0x{opcode:02x}) at byte {offset}")]
    UnsupportedOpcode {
        opcode: u8,
        name: &'static str,
        offset: usize,
    },
    #[error("pickle global `{module}.{name}` is not allowed (at byte {offset}); refusing to load it")]
    ForbiddenGlobal {
        module: String,
        name: String,
        offset: usize,
    },
    #[error("unsupported pickle protocol {protocol} (supported: 2 to 5)")]
    UnsupportedProtocol { protocol: u8 },
    #[error("malformed pickle at byte {offset}: {msg}")]
    Malformed { offset: usize, msg: String },
}

/// Parse a pickle into a [`Value`].
///
/// `allowed_globals` lists the `(module, name)` pairs that `GLOBAL` /
/// `STACK_GLOBAL` may reference; `name` may be `"*"` to allow every name of a
/// module (e.g. `("torch", "*")` for all storage types). Nothing is ever
/// imported or called: allowed globals only appear as [`Value::Global`] nodes.
///
/// Bytes after `STOP` are ignored (like Python's `pickle.load`).
pub fn parse(bytes: &[u8], allowed_globals: &[(&str, &str)]) -> Result<Value, PickleError> {
    Ok(parse_prefix(bytes, allowed_globals)?.0)
}

/// [`parse`] for a pickle followed by other data (several pickles in a row, as the legacy
/// `torch.save` format writes them): the value and the number of bytes up to and including
/// its `STOP`.
pub fn parse_prefix(bytes: &[u8], allowed_globals: &[(&str, &str)]) -> Result<(Value, usize), PickleError> {
    Parser::new(bytes, allowed_globals).run()
}

/// Python's name of a pickle opcode, `"?"` for unknown bytes.
pub fn opcode_name(op: u8) -> &'static str {
    match op {
        b'(' => "MARK",
        b'.' => "STOP",
        b'0' => "POP",
        b'1' => "POP_MARK",
        b'2' => "DUP",
        b'F' => "FLOAT",
        b'I' => "INT",
        b'J' => "BININT",
        b'K' => "BININT1",
        b'L' => "LONG",
        b'M' => "BININT2",
        b'N' => "NONE",
        b'P' => "PERSID",
        b'Q' => "BINPERSID",
        b'R' => "REDUCE",
        b'S' => "STRING",
        b'T' => "BINSTRING",
        b'U' => "SHORT_BINSTRING",
        b'V' => "UNICODE",
        b'X' => "BINUNICODE",
        b'a' => "APPEND",
        b'b' => "BUILD",
        b'c' => "GLOBAL",
        b'd' => "DICT",
        b'}' => "EMPTY_DICT",
        b'e' => "APPENDS",
        b'g' => "GET",
        b'h' => "BINGET",
        b'i' => "INST",
        b'j' => "LONG_BINGET",
        b'l' => "LIST",
        b']' => "EMPTY_LIST",
        b'o' => "OBJ",
        b'p' => "PUT",
        b'q' => "BINPUT",
        b'r' => "LONG_BINPUT",
        b's' => "SETITEM",
        b't' => "TUPLE",
        b')' => "EMPTY_TUPLE",
        b'u' => "SETITEMS",
        b'G' => "BINFLOAT",
        0x80 => "PROTO",
        0x81 => "NEWOBJ",
        0x82 => "EXT1",
        0x83 => "EXT2",
        0x84 => "EXT4",
        0x85 => "TUPLE1",
        0x86 => "TUPLE2",
        0x87 => "TUPLE3",
        0x88 => "NEWTRUE",
        0x89 => "NEWFALSE",
        0x8a => "LONG1",
        0x8b => "LONG4",
        b'B' => "BINBYTES",
        b'C' => "SHORT_BINBYTES",
        0x8c => "SHORT_BINUNICODE",
        0x8d => "BINUNICODE8",
        0x8e => "BINBYTES8",
        0x8f => "EMPTY_SET",
        0x90 => "ADDITEMS",
        0x91 => "FROZENSET",
        0x92 => "NEWOBJ_EX",
        0x93 => "STACK_GLOBAL",
        0x94 => "MEMOIZE",
        0x95 => "FRAME",
        0x96 => "BYTEARRAY8",
        0x97 => "NEXT_BUFFER",
        0x98 => "READONLY_BUFFER",
        _ => "?",
    }
}

/// Arena node: containers hold indices so in-place mutation is visible
/// through every memo reference.
#[derive(Debug, Clone)]
enum Node {
    None,
    Bool(bool),
    Int(i64),
    BigInt(Vec<u8>),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<usize>),
    List(Vec<usize>),
    Dict(Vec<(usize, usize)>),
    Global { module: String, name: String },
    Reduce { func: usize, args: usize },
    Build { obj: usize, state: usize },
    PersId(usize),
}

/// Deepest nesting accepted when building the output tree (also catches cycles).
const MAX_DEPTH: usize = 512;

/// The output tree may always cost this many bytes (see the module docs).
pub const MATERIALIZE_MIN_BYTES: usize = 64 << 20;
/// ... or this many bytes per byte of pickle, if that is more.
pub const MATERIALIZE_BYTES_PER_INPUT_BYTE: usize = 64;

struct Parser<'a> {
    data: &'a [u8],
    pos: usize,
    allowed: &'a [(&'a str, &'a str)],
    arena: Vec<Node>,
    stack: Vec<usize>,
    marks: Vec<usize>,
    memo: HashMap<usize, usize>,
    /// Per dict node: hash of a simple key -> positions with that hash, so SETITEMS
    /// stays linear without copying the key (a memoized 1 MiB key set in many dicts
    /// must not cost 1 MiB per dict).
    dict_index: HashMap<usize, HashMap<u64, Vec<usize>>>,
    /// Hash of each simple key node, computed once.
    key_hashes: HashMap<usize, Option<u64>>,
    /// Offset of the opcode being executed.
    op_at: usize,
}

impl<'a> Parser<'a> {
    fn new(data: &'a [u8], allowed: &'a [(&'a str, &'a str)]) -> Self {
        Parser {
            data,
            pos: 0,
            allowed,
            arena: Vec::new(),
            stack: Vec::new(),
            marks: Vec::new(),
            memo: HashMap::new(),
            dict_index: HashMap::new(),
            key_hashes: HashMap::new(),
            op_at: 0,
        }
    }

    fn malformed(&self, msg: impl Into<String>) -> PickleError {
        PickleError::Malformed {
            offset: self.op_at,
            msg: msg.into(),
        }
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], PickleError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.data.len())
            .ok_or(PickleError::Truncated { offset: self.pos, what })?;
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self, what: &'static str) -> Result<u8, PickleError> {
        Ok(self.take(1, what)?[0])
    }
    fn u16(&mut self, what: &'static str) -> Result<u16, PickleError> {
        let b = self.take(2, what)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self, what: &'static str) -> Result<u32, PickleError> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self, what: &'static str) -> Result<u64, PickleError> {
        let b = self.take(8, what)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    fn len64(&mut self, what: &'static str) -> Result<usize, PickleError> {
        let n = self.u64(what)?;
        usize::try_from(n).map_err(|_| PickleError::Truncated { offset: self.pos, what })
    }
    /// A newline-terminated ASCII line (for `GLOBAL`).
    fn line(&mut self, what: &'static str) -> Result<String, PickleError> {
        let rest = &self.data[self.pos..];
        let nl = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or(PickleError::Truncated { offset: self.pos, what })?;
        let s = std::str::from_utf8(&rest[..nl])
            .map_err(|_| self.malformed(format!("{what} is not valid UTF-8")))?
            .to_string();
        self.pos += nl + 1;
        Ok(s)
    }
    fn utf8(&self, b: &[u8]) -> Result<String, PickleError> {
        String::from_utf8(b.to_vec()).map_err(|_| self.malformed("string is not valid UTF-8"))
    }

    fn push_node(&mut self, n: Node) {
        self.arena.push(n);
        self.stack.push(self.arena.len() - 1);
    }
    fn pop(&mut self) -> Result<usize, PickleError> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.malformed(format!(
                "{} needs a value but the stack is empty",
                opcode_name(self.data[self.op_at])
            )));
        }
        Ok(self.stack.pop().expect("checked non-empty"))
    }
    fn top(&self) -> Result<usize, PickleError> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.malformed(format!(
                "{} needs a value but the stack is empty",
                opcode_name(self.data[self.op_at])
            )));
        }
        Ok(*self.stack.last().expect("checked non-empty"))
    }
    /// Pop everything above the topmost mark, and the mark.
    fn pop_mark(&mut self) -> Result<Vec<usize>, PickleError> {
        let m = self
            .marks
            .pop()
            .ok_or_else(|| self.malformed(format!("{} without a MARK", opcode_name(self.data[self.op_at]))))?;
        Ok(self.stack.split_off(m))
    }
    fn memo_put(&mut self, idx: usize) -> Result<(), PickleError> {
        let v = self.top()?;
        self.memo.insert(idx, v);
        Ok(())
    }
    fn memo_get(&mut self, idx: usize) -> Result<(), PickleError> {
        let v = self
            .memo
            .get(&idx)
            .copied()
            .ok_or_else(|| self.malformed(format!("memo index {idx} was never set")))?;
        self.stack.push(v);
        Ok(())
    }
    fn global(&mut self, module: String, name: String) -> Result<(), PickleError> {
        let ok = self
            .allowed
            .iter()
            .any(|&(m, n)| m == module && (n == name || n == "*"));
        if !ok {
            return Err(PickleError::ForbiddenGlobal {
                module,
                name,
                offset: self.op_at,
            });
        }
        self.push_node(Node::Global { module, name });
        Ok(())
    }
    fn node_mut(&mut self, i: usize) -> &mut Node {
        &mut self.arena[i]
    }
    fn append(&mut self, list: usize, items: Vec<usize>) -> Result<(), PickleError> {
        let err = self.malformed("APPEND(S) target is not a list");
        match self.node_mut(list) {
            Node::List(v) => {
                v.extend(items);
                Ok(())
            }
            _ => Err(err),
        }
    }
    fn set_items(&mut self, dict: usize, kv: Vec<usize>) -> Result<(), PickleError> {
        if kv.len() % 2 == 1 {
            return Err(self.malformed("SETITEMS with an odd number of values"));
        }
        // `collections.OrderedDict()` (how torch pickles state dicts) filled by
        // SETITEMS becomes a plain, ordered Dict.
        if let Node::Reduce { func, args } = &self.arena[dict] {
            let is_od = matches!(&self.arena[*func],
                Node::Global { module, name } if module == "collections" && name == "OrderedDict");
            let no_args = matches!(&self.arena[*args], Node::Tuple(a) if a.is_empty());
            if is_od && no_args {
                self.arena[dict] = Node::Dict(Vec::new());
            }
        }
        if !matches!(self.arena[dict], Node::Dict(_)) {
            return Err(self.malformed("SETITEM(S) target is not a dict"));
        }
        for pair in kv.chunks(2) {
            // Equal simple keys (str / int / bool / bytes / None) replace, as in Python.
            let (k, v) = (pair[0], pair[1]);
            let hash = match self.key_hashes.get(&k) {
                Some(h) => *h,
                None => {
                    let h = key_hash(&self.arena[k]);
                    self.key_hashes.insert(k, h);
                    h
                }
            };
            let Node::Dict(entries) = &self.arena[dict] else {
                unreachable!("checked above")
            };
            let index = self.dict_index.entry(dict).or_default();
            let found = hash.and_then(|h| {
                index.get(&h)?.iter().copied().find(|&i| {
                    let old = entries[i].0;
                    old == k || simple_key_eq(&self.arena[old], &self.arena[k])
                })
            });
            match found {
                Some(i) => {
                    let Node::Dict(entries) = &mut self.arena[dict] else {
                        unreachable!("checked above")
                    };
                    entries[i] = (k, v);
                }
                None => {
                    let at = entries.len();
                    if let Some(h) = hash {
                        index.entry(h).or_default().push(at);
                    }
                    let Node::Dict(entries) = &mut self.arena[dict] else {
                        unreachable!("checked above")
                    };
                    entries.push((k, v));
                }
            }
        }
        Ok(())
    }

    fn run(mut self) -> Result<(Value, usize), PickleError> {
        loop {
            self.op_at = self.pos;
            let op = self.u8("expected an opcode (no STOP)")?;
            match op {
                0x80 => {
                    let p = self.u8("PROTO argument")?;
                    if p > 5 {
                        return Err(PickleError::UnsupportedProtocol { protocol: p });
                    }
                }
                0x95 => {
                    // FRAME: a length hint; the frame's contents follow inline.
                    let n = self.u64("FRAME length")?;
                    if n > (self.data.len() - self.pos) as u64 {
                        return Err(PickleError::Truncated {
                            offset: self.pos,
                            what: "FRAME is longer than the data",
                        });
                    }
                }
                b'.' => {
                    let root = self.pop()?;
                    // metered by the pickle's own length (not by data that follows it)
                    let mut budget = MATERIALIZE_BYTES_PER_INPUT_BYTE
                        .saturating_mul(self.pos)
                        .max(MATERIALIZE_MIN_BYTES);
                    return Ok((self.materialize(root, 0, &mut budget)?, self.pos));
                }
                b'(' => self.marks.push(self.stack.len()),
                b'0' => {
                    if self.marks.last() == Some(&self.stack.len()) {
                        // POP of an empty mark segment pops the mark (as CPython does).
                        self.marks.pop();
                    } else {
                        self.pop()?;
                    }
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let t = self.top()?;
                    self.stack.push(t);
                }
                b'N' => self.push_node(Node::None),
                0x88 => self.push_node(Node::Bool(true)),
                0x89 => self.push_node(Node::Bool(false)),
                b'J' => {
                    let v = self.u32("BININT argument")? as i32;
                    self.push_node(Node::Int(v as i64));
                }
                b'K' => {
                    let v = self.u8("BININT1 argument")?;
                    self.push_node(Node::Int(v as i64));
                }
                b'M' => {
                    let v = self.u16("BININT2 argument")?;
                    self.push_node(Node::Int(v as i64));
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a {
                        self.u8("LONG1 length")? as usize
                    } else {
                        let n = self.u32("LONG4 length")? as i32;
                        if n < 0 {
                            return Err(self.malformed("LONG4 with a negative length"));
                        }
                        n as usize
                    };
                    let b = self.take(n, "LONG bytes")?;
                    let node = if n == 0 {
                        Node::Int(0)
                    } else if n <= 8 {
                        let neg = b[n - 1] & 0x80 != 0;
                        let mut a = [if neg { 0xff } else { 0 }; 8];
                        a[..n].copy_from_slice(b);
                        Node::Int(i64::from_le_bytes(a))
                    } else {
                        Node::BigInt(b.to_vec())
                    };
                    self.push_node(node);
                }
                b'G' => {
                    let b = self.take(8, "BINFLOAT argument")?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    self.push_node(Node::Float(f64::from_be_bytes(a)));
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => self.u32("BINUNICODE length")? as usize,
                        0x8c => self.u8("SHORT_BINUNICODE length")? as usize,
                        _ => self.len64("BINUNICODE8 length")?,
                    };
                    let b = self.take(n, "string bytes")?;
                    let s = self.utf8(b)?;
                    self.push_node(Node::Str(s));
                }
                b'B' | b'C' | 0x8e | 0x96 | b'T' | b'U' => {
                    let n = match op {
                        b'B' => self.u32("BINBYTES length")? as usize,
                        b'C' | b'U' => self.u8("SHORT_BINBYTES length")? as usize,
                        b'T' => {
                            let n = self.u32("BINSTRING length")? as i32;
                            if n < 0 {
                                return Err(self.malformed("BINSTRING with a negative length"));
                            }
                            n as usize
                        }
                        _ => self.len64("BINBYTES8 length")?,
                    };
                    let b = self.take(n, "bytes")?.to_vec();
                    self.push_node(Node::Bytes(b));
                }
                b')' => self.push_node(Node::Tuple(vec![])),
                b't' => {
                    let items = self.pop_mark()?;
                    self.push_node(Node::Tuple(items));
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push_node(Node::Tuple(items));
                }
                b']' => self.push_node(Node::List(vec![])),
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push_node(Node::List(items));
                }
                b'a' => {
                    let v = self.pop()?;
                    let l = self.top()?;
                    self.append(l, vec![v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    let l = self.top()?;
                    self.append(l, items)?;
                }
                b'}' => self.push_node(Node::Dict(vec![])),
                b'd' => {
                    let items = self.pop_mark()?;
                    self.push_node(Node::Dict(vec![]));
                    let d = self.top()?;
                    self.set_items(d, items)?;
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    let d = self.top()?;
                    self.set_items(d, vec![k, v])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let d = self.top()?;
                    self.set_items(d, items)?;
                }
                b'c' => {
                    let module = self.line("GLOBAL module name")?;
                    let name = self.line("GLOBAL attribute name")?;
                    self.global(module, name)?;
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Node::Str(m), Node::Str(n)) = (&self.arena[module], &self.arena[name]) else {
                        return Err(self.malformed("STACK_GLOBAL needs two strings"));
                    };
                    let (m, n) = (m.clone(), n.clone());
                    self.global(m, n)?;
                }
                b'R' | 0x81 => {
                    let args = self.pop()?;
                    let func = self.pop()?;
                    if !matches!(self.arena[args], Node::Tuple(_)) {
                        return Err(self.malformed(format!("{} arguments are not a tuple", opcode_name(op))));
                    }
                    self.push_node(Node::Reduce { func, args });
                }
                b'b' => {
                    let state = self.pop()?;
                    let obj = self.top()?;
                    // Mutate in place: the old node moves to a new slot and the
                    // original slot (seen by memo references) becomes the Build.
                    let old = std::mem::replace(&mut self.arena[obj], Node::None);
                    self.arena.push(old);
                    let moved = self.arena.len() - 1;
                    self.arena[obj] = Node::Build { obj: moved, state };
                }
                b'Q' => {
                    let id = self.pop()?;
                    self.push_node(Node::PersId(id));
                }
                b'q' => {
                    let i = self.u8("BINPUT index")? as usize;
                    self.memo_put(i)?;
                }
                b'r' => {
                    let i = self.u32("LONG_BINPUT index")? as usize;
                    self.memo_put(i)?;
                }
                0x94 => {
                    let i = self.memo.len();
                    self.memo_put(i)?;
                }
                b'h' => {
                    let i = self.u8("BINGET index")? as usize;
                    self.memo_get(i)?;
                }
                b'j' => {
                    let i = self.u32("LONG_BINGET index")? as usize;
                    self.memo_get(i)?;
                }
                _ => {
                    return Err(PickleError::UnsupportedOpcode {
                        opcode: op,
                        name: opcode_name(op),
                        offset: self.op_at,
                    })
                }
            }
        }
    }

    fn materialize(&self, i: usize, depth: usize, budget: &mut usize) -> Result<Value, PickleError> {
        if depth > MAX_DEPTH {
            return Err(self.malformed(format!(
                "value nested deeper than {MAX_DEPTH} levels (or self-referencing)"
            )));
        }
        // Metered in bytes before anything is copied (module docs: resource limits).
        let payload = match &self.arena[i] {
            Node::BigInt(b) | Node::Bytes(b) => b.len(),
            Node::Str(s) => s.len(),
            Node::Global { module, name } => module.len() + name.len(),
            _ => 0,
        };
        let cost = std::mem::size_of::<Value>().saturating_add(payload);
        if *budget < cost {
            return Err(self.malformed("shared references expand to too many values (refusing a memo bomb)"));
        }
        *budget -= cost;
        let m = |j: usize, b: &mut usize| self.materialize(j, depth + 1, b);
        Ok(match &self.arena[i] {
            Node::None => Value::None,
            Node::Bool(b) => Value::Bool(*b),
            Node::Int(v) => Value::Int(*v),
            Node::BigInt(v) => Value::BigInt(v.clone()),
            Node::Float(v) => Value::Float(*v),
            Node::Str(s) => Value::Str(s.clone()),
            Node::Bytes(b) => Value::Bytes(b.clone()),
            Node::Tuple(v) => Value::Tuple(v.iter().map(|&j| m(j, budget)).collect::<Result<_, _>>()?),
            Node::List(v) => Value::List(v.iter().map(|&j| m(j, budget)).collect::<Result<_, _>>()?),
            Node::Dict(v) => Value::Dict(
                v.iter()
                    .map(|&(k, x)| Ok((m(k, budget)?, m(x, budget)?)))
                    .collect::<Result<_, PickleError>>()?,
            ),
            Node::Global { module, name } => Value::Global {
                module: module.clone(),
                name: name.clone(),
            },
            Node::Reduce { func, args } => Value::Reduce {
                func: Box::new(m(*func, budget)?),
                args: Box::new(m(*args, budget)?),
            },
            Node::Build { obj, state } => Value::Build {
                obj: Box::new(m(*obj, budget)?),
                state: Box::new(m(*state, budget)?),
            },
            Node::PersId(v) => Value::PersId(Box::new(m(*v, budget)?)),
        })
    }
}

/// Hash of a dict key that replaces equal keys (str / int / bool / bytes / None);
/// `None` for other keys. `True`/`1` hash alike, as in Python.
fn key_hash(n: &Node) -> Option<u64> {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    match n {
        Node::Str(s) => (0u8, s.as_str()).hash(&mut h),
        Node::Int(i) => (1u8, *i).hash(&mut h),
        Node::Bool(b) => (1u8, *b as i64).hash(&mut h),
        Node::Bytes(b) => (2u8, b.as_slice()).hash(&mut h),
        Node::None => 3u8.hash(&mut h),
        _ => return None,
    }
    Some(h.finish())
}

/// Python equality of two simple dict keys (see [`key_hash`]).
fn simple_key_eq(a: &Node, b: &Node) -> bool {
    let int = |n: &Node| match n {
        Node::Int(i) => Some(*i),
        Node::Bool(b) => Some(*b as i64),
        _ => None,
    };
    match (a, b) {
        (Node::Str(x), Node::Str(y)) => x == y,
        (Node::Bytes(x), Node::Bytes(y)) => x == y,
        (Node::None, Node::None) => true,
        _ => matches!((int(a), int(b)), (Some(x), Some(y)) if x == y),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn malicious_os_system_is_refused() {
        // cos\nsystem\n(S'echo pwned'\ntR.  (protocol 0 style GLOBAL + REDUCE)
        let p = b"\x80\x02cos\nsystem\nX\x0a\x00\x00\x00echo pwned\x85R.";
        let err = parse(p, &[("numpy", "ndarray")]).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("os.system"), "{msg}");
        assert!(matches!(err, PickleError::ForbiddenGlobal { .. }));
        // STACK_GLOBAL variant, protocol 4
        let p = b"\x80\x04\x8c\x05posix\x94\x8c\x06system\x94\x93\x94.";
        let msg = parse(p, &[]).unwrap_err().to_string();
        assert!(msg.contains("posix.system"), "{msg}");
        // builtins.eval via STACK_GLOBAL
        let p = b"\x80\x04\x8c\x08builtins\x8c\x04eval\x93.";
        assert!(parse(p, &[("builtins", "print")]).is_err());
    }

    #[test]
    fn unsupported_opcode_is_named() {
        // INST opcode 'i'
        let p = b"\x80\x02ios\nsystem\n.";
        let err = parse(p, &[("os", "system")]).unwrap_err();
        assert!(err.to_string().contains("INST"), "{err}");
        // text-mode INT
        let err = parse(b"I1\n.", &[]).unwrap_err();
        assert!(err.to_string().contains("INT"), "{err}");
    }

    #[test]
    fn truncated_inputs_error() {
        let full: &[u8] =
            b"\x80\x02}q\x00(X\x01\x00\x00\x00aq\x01K\x01X\x01\x00\x00\x00bq\x02G?\xf0\x00\x00\x00\x00\x00\x00u.";
        let v = parse(full, &[]).unwrap();
        assert_eq!(v.get("a"), Some(&Value::Int(1)));
        assert_eq!(v.get("b"), Some(&Value::Float(1.0)));
        for n in 0..full.len() {
            let r = parse(&full[..n], &[]);
            assert!(r.is_err(), "prefix of {n} bytes parsed");
        }
        assert!(matches!(
            parse(b"\x80\x02X\xff\x00\x00\x00ab", &[]),
            Err(PickleError::Truncated { .. })
        ));
    }

    #[test]
    fn memo_sees_mutation_and_build() {
        // d = {}; memo0 = d; d['k'] = [1]; result = (memo0, d) -> both filled
        let p = b"\x80\x02}q\x00X\x01\x00\x00\x00k]K\x01ash\x00\x86.";
        let v = parse(p, &[]).unwrap();
        let t = v.as_seq().unwrap();
        assert_eq!(t[0], t[1]);
        assert_eq!(t[0].get("k"), Some(&Value::List(vec![Value::Int(1)])));
    }

    #[test]
    fn self_reference_is_refused() {
        // l = []; l.append(l)
        let p = b"\x80\x02]q\x00h\x00a.";
        assert!(parse(p, &[]).is_err());
    }

    #[test]
    fn long_and_negative_ints() {
        let p = b"\x80\x02\x8a\x02\xff\x7fJ\xfe\xff\xff\xff\x8a\x01\xff\x87.";
        let v = parse(p, &[]).unwrap();
        assert_eq!(
            v,
            Value::Tuple(vec![Value::Int(0x7fff), Value::Int(-2), Value::Int(-1)])
        );
    }

    #[test]
    fn wildcard_global() {
        let p = b"\x80\x02ctorch\nBFloat16Storage\nq\x00.";
        let v = parse(p, &[("torch", "*")]).unwrap();
        assert!(v.is_global("torch", "BFloat16Storage"));
        assert!(parse(p, &[("torch", "FloatStorage")]).is_err());
    }

    #[test]
    fn binpersid() {
        let p = b"\x80\x02(X\x07\x00\x00\x00storageq\x00ctorch\nFloatStorage\nX\x01\x00\x00\x000X\x03\x00\x00\x00cpuK\x04tQ.";
        let v = parse(p, &[("torch", "FloatStorage")]).unwrap();
        let Value::PersId(id) = v else { panic!() };
        let t = id.as_seq().unwrap();
        assert_eq!(t[0].as_str(), Some("storage"));
        assert!(t[1].is_global("torch", "FloatStorage"));
        assert_eq!(t[4].as_int(), Some(4));
    }

    #[test]
    fn dict_key_replacement_and_large_dicts() {
        // {'a': 1, 'a': 2} via SETITEMS -> one entry
        let p = b"\x80\x02}(X\x01\x00\x00\x00aK\x01X\x01\x00\x00\x00aK\x02u.";
        let v = parse(p, &[]).unwrap();
        assert_eq!(v.as_dict().unwrap().len(), 1);
        assert_eq!(v.get("a"), Some(&Value::Int(2)));
        // 100k entries in batches, like a big state dict
        let mut p = vec![0x80, 2, b'}'];
        for batch in 0..100 {
            p.push(b'(');
            for i in 0..1000u32 {
                p.push(b'J');
                p.extend_from_slice(&(batch * 1000 + i).to_le_bytes());
                p.push(b'N');
            }
            p.push(b'u');
        }
        p.push(b'.');
        assert_eq!(parse(&p, &[]).unwrap().as_dict().unwrap().len(), 100_000);
    }

    #[test]
    fn ordered_dict_filled_by_setitems_is_a_dict() {
        // OrderedDict() ; memo ; {'w': 1} via SETITEMS
        let p = b"\x80\x02ccollections\nOrderedDict\nq\x00)Rq\x01(X\x01\x00\x00\x00wK\x01u.";
        let v = parse(p, &[("collections", "OrderedDict")]).unwrap();
        assert_eq!(v.get("w"), Some(&Value::Int(1)));
        let p = b"\x80\x02ccollections\nOrderedDict\n)R.";
        let v = parse(p, &[("collections", "OrderedDict")]).unwrap();
        assert!(matches!(v, Value::Reduce { .. }));
        // SETITEMS on any other object is refused, not executed
        let p = b"\x80\x02cm\nf\n)R(K\x01K\x02u.";
        assert!(parse(p, &[("m", "f")]).is_err());
    }
}
