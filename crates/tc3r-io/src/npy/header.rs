//! The NPY header: its Python-literal dictionary (`descr`, `fortran_order`, `shape`) parsed
//! with a small total parser, and written.

use super::*;

/// Parsed NPY header.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Header {
    pub(super) descr: String,
    pub(super) fortran_order: bool,
    pub(super) shape: Vec<usize>,
}

/// A tiny parser for the Python dict literal of an NPY header.
pub(super) struct Lit<'a> {
    s: &'a [u8],
    i: usize,
}

#[derive(Debug)]
pub(super) enum LitVal {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
    Other,
}

impl<'a> Lit<'a> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }
    fn eat(&mut self, c: u8) -> bool {
        self.ws();
        if self.s.get(self.i) == Some(&c) {
            self.i += 1;
            true
        } else {
            false
        }
    }
    fn err(&self, what: &str) -> IoError {
        IoError::BadHeader(format!(
            "{what} at character {} of header {:?}",
            self.i,
            String::from_utf8_lossy(self.s)
        ))
    }
    fn string(&mut self) -> Result<String, IoError> {
        self.ws();
        let q = *self.s.get(self.i).ok_or_else(|| self.err("expected a string"))?;
        if q != b'\'' && q != b'"' {
            return Err(self.err("expected a string"));
        }
        self.i += 1;
        let start = self.i;
        while self.i < self.s.len() && self.s[self.i] != q {
            self.i += 1;
        }
        if self.i >= self.s.len() {
            return Err(self.err("unterminated string"));
        }
        let v = String::from_utf8_lossy(&self.s[start..self.i]).into_owned();
        self.i += 1;
        Ok(v)
    }
    fn value(&mut self) -> Result<LitVal, IoError> {
        self.ws();
        match self.s.get(self.i) {
            Some(b'\'') | Some(b'"') => Ok(LitVal::Str(self.string()?)),
            Some(b'(') => {
                self.i += 1;
                let mut dims = Vec::new();
                loop {
                    if self.eat(b')') {
                        break;
                    }
                    self.ws();
                    let start = self.i;
                    while self.i < self.s.len() && self.s[self.i].is_ascii_digit() {
                        self.i += 1;
                    }
                    // numpy may write `5L` in Python 2 files.
                    let digits = std::str::from_utf8(&self.s[start..self.i]).unwrap_or("");
                    let d: usize = digits
                        .parse()
                        .map_err(|_| self.err("expected a non-negative integer in the shape"))?;
                    dims.push(d);
                    self.eat(b'L');
                    if !self.eat(b',') {
                        if self.eat(b')') {
                            break;
                        }
                        return Err(self.err("expected ',' or ')' in the shape"));
                    }
                }
                Ok(LitVal::Tuple(dims))
            }
            Some(b'T') if self.s[self.i..].starts_with(b"True") => {
                self.i += 4;
                Ok(LitVal::Bool(true))
            }
            Some(b'F') if self.s[self.i..].starts_with(b"False") => {
                self.i += 5;
                Ok(LitVal::Bool(false))
            }
            Some(b'[') => {
                // structured dtype descr: skip to the matching bracket
                let mut depth = 0i32;
                while self.i < self.s.len() {
                    match self.s[self.i] {
                        b'[' | b'(' => depth += 1,
                        b']' | b')' => depth -= 1,
                        _ => {}
                    }
                    self.i += 1;
                    if depth == 0 {
                        break;
                    }
                }
                Ok(LitVal::Other)
            }
            _ => Err(self.err("unexpected value")),
        }
    }
}

pub(super) fn parse_header(text: &[u8]) -> Result<Header, IoError> {
    let mut p = Lit { s: text, i: 0 };
    if !p.eat(b'{') {
        return Err(p.err("expected '{'"));
    }
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    loop {
        if p.eat(b'}') {
            break;
        }
        let key = p.string()?;
        if !p.eat(b':') {
            return Err(p.err("expected ':'"));
        }
        let v = p.value()?;
        match (key.as_str(), v) {
            ("descr", LitVal::Str(s)) => descr = Some(s),
            ("descr", _) => return Err(IoError::UnsupportedDtype("structured dtype (record array)".into())),
            ("fortran_order", LitVal::Bool(b)) => fortran = Some(b),
            ("shape", LitVal::Tuple(t)) => shape = Some(t),
            (k, _) => return Err(p.err(&format!("unexpected key or value for '{k}'"))),
        }
        if !p.eat(b',') {
            if p.eat(b'}') {
                break;
            }
            return Err(p.err("expected ',' or '}'"));
        }
    }
    Ok(Header {
        descr: descr.ok_or_else(|| IoError::BadHeader("header has no 'descr'".into()))?,
        fortran_order: fortran.ok_or_else(|| IoError::BadHeader("header has no 'fortran_order'".into()))?,
        shape: shape.ok_or_else(|| IoError::BadHeader("header has no 'shape'".into()))?,
    })
}

/// (dtype, big_endian); `None` for an object array.
pub(super) fn parse_descr(descr: &str) -> Result<(Option<DType>, bool), IoError> {
    let (order, code) = match descr.as_bytes().first() {
        Some(b'<' | b'>' | b'|' | b'=') => (descr.as_bytes()[0], &descr[1..]),
        _ => (b'=', descr),
    };
    let big = order == b'>';
    let dt = match code {
        "u1" | "B" => DType::U8,
        "i1" | "b" => DType::I8,
        "u2" => DType::U16,
        "i2" => DType::I16,
        "u4" => DType::U32,
        "i4" => DType::I32,
        "u8" => DType::U64,
        "i8" => DType::I64,
        "b1" | "?" => DType::Bool,
        "f2" | "e" => DType::F16,
        "f4" | "f" => DType::F32,
        "f8" | "d" => DType::F64,
        "O" | "O8" | "O4" => return Ok((None, big)),
        _ => return Err(IoError::UnsupportedDtype(descr.to_string())),
    };
    Ok((Some(dt), big))
}

pub(super) fn header_bytes(descr: &str, shape: &[usize]) -> Vec<u8> {
    let shape_s = match shape.len() {
        1 => format!("({},)", shape[0]),
        _ => format!(
            "({})",
            shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")
        ),
    };
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_s}, }}");
    // total = magic(6) + version(2) + len(2 or 4) + dict + padding + '\n', multiple of 64
    let (ver, lenbytes) = if dict.len() + 1 + 10 < 65536 {
        (1u8, 2)
    } else {
        (2u8, 4)
    };
    let pre = 6 + 2 + lenbytes;
    let total = (pre + dict.len() + 1).div_ceil(64) * 64;
    let hlen = total - pre;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"\x93NUMPY");
    out.push(ver);
    out.push(0);
    if ver == 1 {
        out.extend_from_slice(&(hlen as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&(hlen as u32).to_le_bytes());
    }
    out.extend_from_slice(dict.as_bytes());
    out.resize(total - 1, b' ');
    out.push(b'\n');
    out
}
