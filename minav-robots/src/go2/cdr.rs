//! A small CDR codec for the Go2's `@final` DDS types, in both encapsulations Cyclone may use
//! (the OMG XTypes rules): XCDR1 (`00 01`, little-endian; `00 00` big-endian), where 8-byte
//! members align to 8, and XCDR2 (`00 07`; `00 06`), where nothing aligns beyond 4 and a
//! 4-byte DHEADER precedes every array or sequence of non-primitive elements.
//!
//! Alignment is relative to the first byte after the 4-byte encapsulation header, which is
//! what RustDDS hands its adapters. Readers tolerate trailing bytes (ROS 2's variant of
//! `SportModeState_` lacks the last member) and never allocate more than the input holds.

/// The encapsulation of a serialized sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Encoding {
    /// XCDR1 (plain CDR), little-endian: header `00 01 00 00`.
    Xcdr1Le,
    /// XCDR1, big-endian: header `00 00 00 00`.
    Xcdr1Be,
    /// XCDR2 plain, little-endian: header `00 07 00 00`.
    Xcdr2Le,
    /// XCDR2 plain, big-endian: header `00 06 00 00`.
    Xcdr2Be,
}

/// Every encoding, for tests that must hold in each.
pub const ENCODINGS: [Encoding; 4] = [Encoding::Xcdr1Le, Encoding::Xcdr1Be, Encoding::Xcdr2Le, Encoding::Xcdr2Be];

impl Encoding {
    /// The encoding of a 2-byte representation identifier, if it is one of the four.
    pub fn from_id(id: [u8; 2]) -> Option<Self> {
        match id {
            [0, 1] => Some(Self::Xcdr1Le),
            [0, 0] => Some(Self::Xcdr1Be),
            [0, 7] => Some(Self::Xcdr2Le),
            [0, 6] => Some(Self::Xcdr2Be),
            _ => None,
        }
    }

    /// The 2-byte representation identifier.
    pub fn id(self) -> [u8; 2] {
        match self {
            Self::Xcdr1Le => [0, 1],
            Self::Xcdr1Be => [0, 0],
            Self::Xcdr2Le => [0, 7],
            Self::Xcdr2Be => [0, 6],
        }
    }

    fn little(self) -> bool {
        matches!(self, Self::Xcdr1Le | Self::Xcdr2Le)
    }

    /// True for XCDR2.
    pub fn is_xcdr2(self) -> bool {
        matches!(self, Self::Xcdr2Le | Self::Xcdr2Be)
    }

    fn max_align(self) -> usize {
        if self.is_xcdr2() { 4 } else { 8 }
    }
}

/// A decoding failure: what was being read and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DecodeError {
    /// The type being decoded.
    pub type_name: &'static str,
    /// What went wrong.
    pub reason: String,
    /// Byte offset after the encapsulation header.
    pub offset: usize,
}

impl std::fmt::Display for DecodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot decode {}: {} at byte {} of the payload", self.type_name, self.reason, self.offset)
    }
}

impl std::error::Error for DecodeError {}

/// Serializes into a byte buffer.
#[derive(Debug, Clone)]
pub struct Writer {
    buf: Vec<u8>,
    enc: Encoding,
}

macro_rules! put {
    ($name:ident, $t:ty) => {
        #[doc = concat!("Writes a `", stringify!($t), "`, aligned.")]
        pub fn $name(&mut self, v: $t) {
            self.align(std::mem::size_of::<$t>());
            let b = if self.enc.little() { v.to_le_bytes() } else { v.to_be_bytes() };
            self.buf.extend_from_slice(&b);
        }
    };
}

impl Writer {
    /// An empty payload in `enc`.
    pub fn new(enc: Encoding) -> Self {
        Self { buf: Vec::new(), enc }
    }

    /// The encoding.
    pub fn encoding(&self) -> Encoding {
        self.enc
    }

    fn align(&mut self, size: usize) {
        let a = size.min(self.enc.max_align());
        while !self.buf.len().is_multiple_of(a) {
            self.buf.push(0);
        }
    }

    put!(i16, i16);
    put!(u16, u16);
    put!(i32, i32);
    put!(u32, u32);
    put!(i64, i64);
    put!(u64, u64);
    put!(f32, f32);
    put!(f64, f64);

    /// Writes a byte.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// Writes a boolean as one byte.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    /// Writes a string: length including the NUL, the bytes, the NUL.
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// Writes a `sequence<uint8>`.
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
    }

    /// In XCDR2, reserves a DHEADER (the byte length of what follows, filled by
    /// [`end_delimited`](Self::end_delimited)); in XCDR1 writes nothing.
    pub fn begin_delimited(&mut self) -> Option<usize> {
        if !self.enc.is_xcdr2() {
            return None;
        }
        self.u32(0);
        Some(self.buf.len())
    }

    /// Fills the DHEADER reserved by [`begin_delimited`](Self::begin_delimited).
    pub fn end_delimited(&mut self, start: Option<usize>) {
        if let Some(start) = start {
            let n = (self.buf.len() - start) as u32;
            let b = if self.enc.little() { n.to_le_bytes() } else { n.to_be_bytes() };
            self.buf[start - 4..start].copy_from_slice(&b);
        }
    }

    /// The payload bytes.
    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }
}

/// Deserializes from a payload.
#[derive(Debug, Clone)]
pub struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    enc: Encoding,
    type_name: &'static str,
}

macro_rules! get {
    ($name:ident, $t:ty) => {
        #[doc = concat!("Reads a `", stringify!($t), "`, aligned.")]
        pub fn $name(&mut self) -> Result<$t, DecodeError> {
            const N: usize = std::mem::size_of::<$t>();
            self.align(N)?;
            let b: [u8; N] = self.take(N, stringify!($t))?.try_into().expect("N bytes");
            Ok(if self.enc.little() { <$t>::from_le_bytes(b) } else { <$t>::from_be_bytes(b) })
        }
    };
}

impl<'a> Reader<'a> {
    /// A reader over `buf` (without the encapsulation header) for `type_name`'s errors.
    pub fn new(buf: &'a [u8], enc: Encoding, type_name: &'static str) -> Self {
        Self { buf, pos: 0, enc, type_name }
    }

    /// The encoding.
    pub fn encoding(&self) -> Encoding {
        self.enc
    }

    /// An error at the current position.
    pub fn error(&self, reason: impl Into<String>) -> DecodeError {
        DecodeError { type_name: self.type_name, reason: reason.into(), offset: self.pos }
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], DecodeError> {
        if self.buf.len() - self.pos < n {
            return Err(self.error(format!("{what} needs {n} bytes, {} left", self.buf.len() - self.pos)));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn align(&mut self, size: usize) -> Result<(), DecodeError> {
        let a = size.min(self.enc.max_align());
        let pad = (a - self.pos % a) % a;
        self.take(pad, "padding").map(|_| ())
    }

    get!(i16, i16);
    get!(u16, u16);
    get!(i32, i32);
    get!(u32, u32);
    get!(i64, i64);
    get!(u64, u64);
    get!(f32, f32);
    get!(f64, f64);

    /// Reads a byte.
    pub fn u8(&mut self) -> Result<u8, DecodeError> {
        Ok(self.take(1, "u8")?[0])
    }

    /// Reads a boolean (any non-zero byte is true).
    pub fn bool(&mut self) -> Result<bool, DecodeError> {
        Ok(self.u8()? != 0)
    }

    /// Reads `N` `f32`s.
    pub fn f32s<const N: usize>(&mut self) -> Result<[f32; N], DecodeError> {
        let mut out = [0.0; N];
        for o in &mut out {
            *o = self.f32()?;
        }
        Ok(out)
    }

    /// Reads a string (length including the NUL; UTF-8).
    pub fn string(&mut self) -> Result<String, DecodeError> {
        let n = self.u32()? as usize;
        if n == 0 {
            // Some writers send an empty string as length 0; accept it.
            return Ok(String::new());
        }
        let b = self.take(n, "string")?;
        let (body, nul) = b.split_at(n - 1);
        if nul != [0] {
            return Err(self.error("string is not NUL-terminated"));
        }
        String::from_utf8(body.to_vec()).map_err(|_| self.error("string is not UTF-8"))
    }

    /// Reads a `sequence<uint8>`.
    pub fn bytes(&mut self) -> Result<Vec<u8>, DecodeError> {
        let n = self.u32()? as usize;
        Ok(self.take(n, "byte sequence")?.to_vec())
    }

    /// A sequence length that cannot exceed what is left (each element taking at least
    /// `min_element_bytes`).
    pub fn length(&mut self, min_element_bytes: usize) -> Result<usize, DecodeError> {
        let n = self.u32()? as usize;
        let left = self.buf.len() - self.pos;
        if n.saturating_mul(min_element_bytes.max(1)) > left {
            return Err(self.error(format!("sequence of {n} elements cannot fit in the {left} bytes left")));
        }
        Ok(n)
    }

    /// In XCDR2 reads a DHEADER and returns the end position it announces; in XCDR1 nothing.
    pub fn begin_delimited(&mut self) -> Result<Option<usize>, DecodeError> {
        if !self.enc.is_xcdr2() {
            return Ok(None);
        }
        let n = self.u32()? as usize;
        if n > self.buf.len() - self.pos {
            return Err(self.error(format!("DHEADER announces {n} bytes, {} left", self.buf.len() - self.pos)));
        }
        Ok(Some(self.pos + n))
    }

    /// Moves to the end a DHEADER announced (skipping members this decoder does not know).
    pub fn end_delimited(&mut self, end: Option<usize>) -> Result<(), DecodeError> {
        if let Some(end) = end {
            if self.pos > end {
                return Err(self.error(format!("read past the delimited end at byte {end}")));
            }
            self.pos = end;
        }
        Ok(())
    }

    /// True when nothing is left.
    pub fn is_empty(&self) -> bool {
        self.pos >= self.buf.len()
    }
}

/// A DDS type with its registered name and CDR layout.
pub trait CdrType: Sized {
    /// The registered type name (with `::`).
    const TYPE_NAME: &'static str;

    /// Writes the members in order.
    fn write(&self, w: &mut Writer);

    /// Reads the members in order.
    ///
    /// # Errors
    ///
    /// [`DecodeError`] naming the member's offset.
    fn read(r: &mut Reader<'_>) -> Result<Self, DecodeError>;

    /// The payload (without encapsulation header) in `enc`.
    fn to_payload(&self, enc: Encoding) -> Vec<u8> {
        let mut w = Writer::new(enc);
        self.write(&mut w);
        w.into_bytes()
    }

    /// Decodes a payload (without encapsulation header); trailing bytes are ignored.
    ///
    /// # Errors
    ///
    /// [`DecodeError`].
    fn from_payload(bytes: &[u8], enc: Encoding) -> Result<Self, DecodeError> {
        Self::read(&mut Reader::new(bytes, enc, Self::TYPE_NAME))
    }

    /// The full serialized sample: encapsulation header, payload, padding to 4 bytes (the
    /// padding count in the options' low bits, as the XTypes spec asks).
    fn to_wire(&self, enc: Encoding) -> Vec<u8> {
        let payload = self.to_payload(enc);
        let pad = (4 - payload.len() % 4) % 4;
        let [a, b] = enc.id();
        let mut out = vec![a, b, 0, pad as u8];
        out.extend_from_slice(&payload);
        out.resize(out.len() + pad, 0);
        out
    }

    /// Decodes a full serialized sample (header first).
    ///
    /// # Errors
    ///
    /// [`DecodeError`] for a short input, an unsupported encapsulation, or a bad payload.
    fn from_wire(bytes: &[u8]) -> Result<Self, DecodeError> {
        let err = |reason: String| DecodeError { type_name: Self::TYPE_NAME, reason, offset: 0 };
        if bytes.len() < 4 {
            return Err(err(format!("{} bytes is shorter than the encapsulation header", bytes.len())));
        }
        let enc = Encoding::from_id([bytes[0], bytes[1]])
            .ok_or_else(|| err(format!("unsupported encapsulation {:02x} {:02x}", bytes[0], bytes[1])))?;
        Self::from_payload(&bytes[4..], enc)
    }
}
