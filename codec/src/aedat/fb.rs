//! Minimal, bounds-checked flatbuffers access written by hand for the few AEDAT 4.0 schemas:
//! a table reader over untrusted bytes and a front-to-back builder.
//!
//! Reading never panics: every offset is checked against the buffer and a bad one gives
//! [`Bad`]. Building lays out each table by hand (fixed field offsets, 8-byte aligned tables)
//! and keeps every scalar naturally aligned relative to the start of the size prefix, which is
//! what the C++ and Rust verifiers check.

/// A malformed flatbuffer (what is wrong).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Bad(pub &'static str);

type R<T> = Result<T, Bad>;

fn slice(b: &[u8], pos: usize, len: usize) -> R<&[u8]> {
    pos.checked_add(len)
        .and_then(|end| b.get(pos..end))
        .ok_or(Bad("offset out of bounds"))
}

pub(crate) fn read_u32(b: &[u8], pos: usize) -> R<u32> {
    let s = slice(b, pos, 4)?;
    Ok(u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

fn read_u16(b: &[u8], pos: usize) -> R<u16> {
    let s = slice(b, pos, 2)?;
    Ok(u16::from_le_bytes([s[0], s[1]]))
}

fn fixed<const N: usize>(b: &[u8], pos: usize) -> R<[u8; N]> {
    let s = slice(b, pos, N)?;
    let mut a = [0u8; N];
    a.copy_from_slice(s);
    Ok(a)
}

/// A table inside a flatbuffer `b` (offsets relative to `b`'s start, i.e. after any size
/// prefix).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Table<'a> {
    b: &'a [u8],
    pos: usize,
    vt: usize,
    vt_len: usize,
}

impl<'a> Table<'a> {
    /// The root table of `b` (not size-prefixed), checking its 4-byte identifier.
    pub(crate) fn root(b: &'a [u8], ident: &[u8; 4]) -> R<Table<'a>> {
        if slice(b, 4, 4)? != ident {
            return Err(Bad("wrong file identifier"));
        }
        let pos = read_u32(b, 0)? as usize;
        Table::at(b, pos)
    }

    fn at(b: &'a [u8], pos: usize) -> R<Table<'a>> {
        let soff = i64::from(i32::from_le_bytes(fixed(b, pos)?));
        let vt = i64::try_from(pos)
            .ok()
            .and_then(|p| p.checked_sub(soff))
            .and_then(|v| usize::try_from(v).ok())
            .ok_or(Bad("vtable offset out of bounds"))?;
        let vt_len = usize::from(read_u16(b, vt)?);
        if vt_len < 4 || vt_len % 2 != 0 {
            return Err(Bad("bad vtable size"));
        }
        let table_len = usize::from(read_u16(b, vt + 2)?);
        slice(b, vt, vt_len)?;
        slice(b, pos, table_len.max(4))?;
        Ok(Table { b, pos, vt, vt_len })
    }

    /// Absolute position of field `idx`, `None` when absent.
    fn field(&self, idx: usize) -> R<Option<usize>> {
        let entry = 4 + 2 * idx;
        if entry + 2 > self.vt_len {
            return Ok(None);
        }
        let off = read_u16(self.b, self.vt + entry)?;
        Ok((off != 0).then_some(self.pos + usize::from(off)))
    }

    pub(crate) fn i64(&self, idx: usize, default: i64) -> R<i64> {
        match self.field(idx)? {
            Some(p) => Ok(i64::from_le_bytes(fixed(self.b, p)?)),
            None => Ok(default),
        }
    }

    pub(crate) fn i32(&self, idx: usize, default: i32) -> R<i32> {
        match self.field(idx)? {
            Some(p) => Ok(i32::from_le_bytes(fixed(self.b, p)?)),
            None => Ok(default),
        }
    }

    pub(crate) fn i16(&self, idx: usize, default: i16) -> R<i16> {
        match self.field(idx)? {
            Some(p) => Ok(i16::from_le_bytes(fixed(self.b, p)?)),
            None => Ok(default),
        }
    }

    pub(crate) fn i8(&self, idx: usize, default: i8) -> R<i8> {
        match self.field(idx)? {
            Some(p) => Ok(i8::from_le_bytes(fixed(self.b, p)?)),
            None => Ok(default),
        }
    }

    pub(crate) fn f32(&self, idx: usize, default: f32) -> R<f32> {
        match self.field(idx)? {
            Some(p) => Ok(f32::from_le_bytes(fixed(self.b, p)?)),
            None => Ok(default),
        }
    }

    /// The bytes of a struct field of `len` bytes stored inline.
    pub(crate) fn inline(&self, idx: usize, len: usize) -> R<Option<&'a [u8]>> {
        match self.field(idx)? {
            Some(p) => Ok(Some(slice(self.b, p, len)?)),
            None => Ok(None),
        }
    }

    fn deref(&self, idx: usize) -> R<Option<usize>> {
        match self.field(idx)? {
            Some(p) => {
                let off = read_u32(self.b, p)? as usize;
                p.checked_add(off)
                    .map(Some)
                    .ok_or(Bad("offset out of bounds"))
            }
            None => Ok(None),
        }
    }

    /// A vector of `elem` -byte elements: its bytes and its length.
    pub(crate) fn vector(&self, idx: usize, elem: usize) -> R<Option<(&'a [u8], usize)>> {
        let Some(p) = self.deref(idx)? else {
            return Ok(None);
        };
        let n = read_u32(self.b, p)? as usize;
        let bytes = n.checked_mul(elem).ok_or(Bad("vector too long"))?;
        Ok(Some((slice(self.b, p + 4, bytes)?, n)))
    }

    /// A string field.
    pub(crate) fn string(&self, idx: usize) -> R<Option<&'a str>> {
        match self.vector(idx, 1)? {
            Some((bytes, _)) => std::str::from_utf8(bytes)
                .map(Some)
                .map_err(|_| Bad("string is not UTF-8")),
            None => Ok(None),
        }
    }

    /// The tables of a vector-of-tables field.
    pub(crate) fn tables(&self, idx: usize) -> R<TableIter<'a>> {
        let Some(p) = self.deref(idx)? else {
            return Ok(TableIter {
                b: self.b,
                pos: 0,
                left: 0,
            });
        };
        let n = read_u32(self.b, p)? as usize;
        slice(
            self.b,
            p + 4,
            n.checked_mul(4).ok_or(Bad("vector too long"))?,
        )?;
        Ok(TableIter {
            b: self.b,
            pos: p + 4,
            left: n,
        })
    }
}

/// Iterator over a vector of tables.
#[derive(Debug)]
pub(crate) struct TableIter<'a> {
    b: &'a [u8],
    pos: usize,
    left: usize,
}

impl TableIter<'_> {
    pub(crate) fn len(&self) -> usize {
        self.left
    }
}

impl<'a> Iterator for TableIter<'a> {
    type Item = R<Table<'a>>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.left == 0 {
            return None;
        }
        self.left -= 1;
        let p = self.pos;
        self.pos += 4;
        Some(read_u32(self.b, p).and_then(|off| Table::at(self.b, p + off as usize)))
    }
}

/// Front-to-back builder of one size-prefixed flatbuffer. Positions are absolute in the
/// output, whose byte 0 is the size prefix; flatbuffer offsets are relative to byte 4.
#[derive(Debug)]
pub(crate) struct Builder {
    pub(crate) buf: Vec<u8>,
}

impl Builder {
    /// Size prefix, root offset and identifier placeholders.
    pub(crate) fn new(ident: &[u8; 4], capacity: usize) -> Builder {
        let mut buf = Vec::with_capacity(capacity + 64);
        buf.extend_from_slice(&[0; 8]);
        buf.extend_from_slice(ident);
        Builder { buf }
    }

    /// Pads with zeros until `len % align == rem`.
    pub(crate) fn pad(&mut self, align: usize, rem: usize) {
        while self.buf.len() % align != rem {
            self.buf.push(0);
        }
    }

    /// Writes a vtable (`fields[i]` = offset of field i in the table, 0 absent).
    pub(crate) fn vtable(&mut self, table_len: u16, fields: &[u16]) -> usize {
        self.pad(2, 0);
        let pos = self.buf.len();
        let vt_len = u16::try_from(4 + 2 * fields.len()).unwrap_or(u16::MAX);
        self.buf.extend_from_slice(&vt_len.to_le_bytes());
        self.buf.extend_from_slice(&table_len.to_le_bytes());
        for f in fields {
            self.buf.extend_from_slice(&f.to_le_bytes());
        }
        pos
    }

    /// Starts a table of `len` zeroed bytes at an 8-aligned position, pointing at `vtable`.
    /// Returns its position.
    pub(crate) fn table(&mut self, vtable: usize, len: usize) -> usize {
        self.pad(8, 0);
        let pos = self.buf.len();
        self.buf.resize(pos + len, 0);
        // Tables are far smaller than 2 GiB here; the cast cannot truncate.
        let soff = (pos - vtable) as i32;
        self.put(pos, &soff.to_le_bytes());
        pos
    }

    /// Overwrites bytes at `pos`.
    pub(crate) fn put(&mut self, pos: usize, bytes: &[u8]) {
        if let Some(dst) = self.buf.get_mut(pos..pos + bytes.len()) {
            dst.copy_from_slice(bytes);
        }
    }

    /// Points the uoffset at `field` to `target` (which must follow it).
    pub(crate) fn link(&mut self, field: usize, target: usize) {
        let off = u32::try_from(target - field).unwrap_or(0);
        self.put(field, &off.to_le_bytes());
    }

    /// Starts a vector of `n` elements whose data is aligned to `align`: writes the length and
    /// returns the position of the length (the vector's address).
    pub(crate) fn vector_len(&mut self, n: usize, align: usize) -> usize {
        let align = align.max(4);
        self.pad(align, align - 4);
        let pos = self.buf.len();
        let n = u32::try_from(n).unwrap_or(u32::MAX);
        self.buf.extend_from_slice(&n.to_le_bytes());
        pos
    }

    /// Appends a string (length, bytes, NUL) and returns its address.
    pub(crate) fn string(&mut self, s: &str) -> usize {
        let pos = self.vector_len(s.len(), 4);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        pos
    }

    /// Sets the root table and the size prefix; returns the bytes.
    pub(crate) fn finish(mut self, root: usize) -> Vec<u8> {
        self.pad(4, 0);
        let size = u32::try_from(self.buf.len() - 4).unwrap_or(u32::MAX);
        let root_off = u32::try_from(root - 4).unwrap_or(0);
        self.put(0, &size.to_le_bytes());
        self.put(4, &root_off.to_le_bytes());
        self.buf
    }
}
