//! PyTorch `.pth` files as `torch.save` writes them since 1.6: a zip archive of stored (not
//! deflated) entries `<name>/data.pkl` (a pickle, protocol 2) plus one raw little-endian storage
//! per tensor under `<name>/data/<key>`.
//!
//! The pickle interpreter here runs the opcode subset `torch.save` emits for state dicts, training
//! checkpoints (optimiser and scheduler state) and tensors. It builds no Python objects: unknown
//! globals become opaque values, and only tensors reachable from the chosen state dict are read.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;

use super::WeightsError;
use super::tensors::{DType, SourceFormat, StateDict, Tensor, decode_le};

// ---------------------------------------------------------------------------------------------
// Zip (stored entries only; PyTorch never compresses)
// ---------------------------------------------------------------------------------------------

struct ZipEntry<'a> {
    name: String,
    data: &'a [u8],
}

fn u16le(b: &[u8], at: usize) -> Option<usize> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?) as usize)
}
fn u32le(b: &[u8], at: usize) -> Option<usize> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?) as usize)
}

fn crc32(data: &[u8]) -> u32 {
    // Bitwise CRC-32 (IEEE, reflected); ~13 MB of weights take a few tens of ms.
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(|| {
        let mut t = [0u32; 256];
        for (i, e) in t.iter_mut().enumerate() {
            let mut c = i as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
            *e = c;
        }
        t
    });
    let mut c = !0u32;
    for &b in data {
        c = t[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

fn read_zip(bytes: &[u8]) -> Result<Vec<ZipEntry<'_>>, WeightsError> {
    let bad = |why: String| WeightsError::BadZip { why };
    // End of central directory: 22 bytes + up to 64 KiB comment, at the end of the file.
    let lo = bytes.len().saturating_sub(22 + 65_535);
    let eocd = (lo..bytes.len().saturating_sub(21))
        .rev()
        .find(|&i| bytes[i..i + 4] == [0x50, 0x4b, 0x05, 0x06])
        .ok_or_else(|| bad("no end-of-central-directory record (file truncated?)".into()))?;
    let count = u16le(bytes, eocd + 10).expect("inside the EOCD");
    let cd_off = u32le(bytes, eocd + 16).expect("inside the EOCD");
    if count == 0xffff || cd_off == 0xffff_ffff {
        return Err(bad(
            "zip64 archives (> 4 GiB or > 65535 entries) are not supported".into(),
        ));
    }
    let mut entries = Vec::with_capacity(count);
    let mut p = cd_off;
    for _ in 0..count {
        let hdr = |at: usize| {
            bad(format!(
                "central directory entry at byte {at} is cut off or corrupt"
            ))
        };
        if bytes.get(p..p + 4) != Some(&[0x50, 0x4b, 0x01, 0x02]) {
            return Err(hdr(p));
        }
        let method = u16le(bytes, p + 10).ok_or_else(|| hdr(p))?;
        let crc = u32le(bytes, p + 16).ok_or_else(|| hdr(p))? as u32;
        let csize = u32le(bytes, p + 20).ok_or_else(|| hdr(p))?;
        let usize_ = u32le(bytes, p + 24).ok_or_else(|| hdr(p))?;
        let nlen = u16le(bytes, p + 28).ok_or_else(|| hdr(p))?;
        let elen = u16le(bytes, p + 30).ok_or_else(|| hdr(p))?;
        let clen = u16le(bytes, p + 32).ok_or_else(|| hdr(p))?;
        let loff = u32le(bytes, p + 42).ok_or_else(|| hdr(p))?;
        let name = bytes.get(p + 46..p + 46 + nlen).ok_or_else(|| hdr(p))?;
        let name = String::from_utf8_lossy(name).into_owned();
        p += 46 + nlen + elen + clen;
        if method != 0 {
            return Err(bad(format!(
                "entry {name} is compressed (method {method}); PyTorch writes stored entries"
            )));
        }
        if csize == 0xffff_ffff || usize_ == 0xffff_ffff || loff == 0xffff_ffff {
            return Err(bad(format!(
                "entry {name} needs zip64, which is not supported"
            )));
        }
        if bytes.get(loff..loff + 4) != Some(&[0x50, 0x4b, 0x03, 0x04]) {
            return Err(bad(format!(
                "local header of {name} at byte {loff} is missing"
            )));
        }
        let lnlen = u16le(bytes, loff + 26).ok_or_else(|| hdr(loff))?;
        let lelen = u16le(bytes, loff + 28).ok_or_else(|| hdr(loff))?;
        let start = loff + 30 + lnlen + lelen;
        let data = bytes
            .get(start..start + csize)
            .ok_or_else(|| WeightsError::Truncated {
                key: name.clone(),
                need: start + csize,
                have: bytes.len(),
            })?;
        if crc32(data) != crc {
            return Err(bad(format!("entry {name}: CRC mismatch (file corrupt)")));
        }
        entries.push(ZipEntry { name, data });
    }
    Ok(entries)
}

// ---------------------------------------------------------------------------------------------
// Pickle
// ---------------------------------------------------------------------------------------------

type Shared<T> = Rc<RefCell<T>>;

// Scalars keep their payloads for `Debug` output when a pickle is diagnosed.
#[allow(dead_code)]
#[derive(Clone, Debug)]
enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Rc<Vec<Value>>),
    List(Shared<Vec<Value>>),
    Dict(Shared<Vec<(Value, Value)>>),
    Global(Rc<(String, String)>),
    Storage(Rc<StorageRef>),
    Tensor(Rc<TensorRef>),
    /// The result of calling something we do not model (kept only so the stack stays balanced).
    Opaque,
    Mark,
}

#[derive(Debug)]
struct StorageRef {
    key: String,
    dtype: Option<DType>,
    type_name: String,
}

#[derive(Debug)]
struct TensorRef {
    storage: Rc<StorageRef>,
    offset: usize,
    shape: Vec<usize>,
    stride: Vec<usize>,
}

fn storage_dtype(name: &str) -> Option<DType> {
    Some(match name {
        "FloatStorage" => DType::F32,
        "HalfStorage" => DType::F16,
        "BFloat16Storage" => DType::BF16,
        "DoubleStorage" => DType::F64,
        _ => return None,
    })
}

struct Unpickler<'a> {
    b: &'a [u8],
    p: usize,
    stack: Vec<Value>,
    memo: BTreeMap<u32, Value>,
}

impl<'a> Unpickler<'a> {
    fn err(&self, why: impl Into<String>) -> WeightsError {
        WeightsError::BadPickle {
            at: self.p,
            why: why.into(),
        }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], WeightsError> {
        let s = self
            .b
            .get(self.p..self.p + n)
            .ok_or_else(|| self.err("pickle ends inside an opcode"))?;
        self.p += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, WeightsError> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, WeightsError> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }
    fn line(&mut self) -> Result<String, WeightsError> {
        let rest = &self.b[self.p.min(self.b.len())..];
        let n = rest
            .iter()
            .position(|&c| c == b'\n')
            .ok_or_else(|| self.err("unterminated text line"))?;
        let s = String::from_utf8_lossy(&rest[..n]).into_owned();
        self.p += n + 1;
        Ok(s)
    }
    fn pop(&mut self) -> Result<Value, WeightsError> {
        self.stack.pop().ok_or_else(|| self.err("stack underflow"))
    }
    fn pop_mark(&mut self) -> Result<Vec<Value>, WeightsError> {
        let m = self
            .stack
            .iter()
            .rposition(|v| matches!(v, Value::Mark))
            .ok_or_else(|| self.err("no MARK on the stack"))?;
        let items = self.stack.split_off(m + 1);
        self.stack.pop();
        Ok(items)
    }
    fn top(&mut self) -> Result<&mut Value, WeightsError> {
        let p = self.p;
        self.stack.last_mut().ok_or(WeightsError::BadPickle {
            at: p,
            why: "stack underflow".into(),
        })
    }
    fn str_val(&mut self, n: usize) -> Result<Value, WeightsError> {
        Ok(Value::Str(
            String::from_utf8_lossy(self.take(n)?).into_owned(),
        ))
    }

    fn run(mut self) -> Result<Value, WeightsError> {
        loop {
            let op = self.u8()?;
            match op {
                0x80 => {
                    self.u8()?; // PROTO
                }
                0x95 => {
                    self.take(8)?; // FRAME
                }
                b'}' => self.stack.push(Value::Dict(Rc::default())),
                b']' => self.stack.push(Value::List(Rc::default())),
                b')' => self.stack.push(Value::Tuple(Rc::default())),
                b'(' => self.stack.push(Value::Mark),
                b'N' => self.stack.push(Value::None),
                0x88 => self.stack.push(Value::Bool(true)),
                0x89 => self.stack.push(Value::Bool(false)),
                b'K' => {
                    let v = self.u8()? as i64;
                    self.stack.push(Value::Int(v))
                }
                b'M' => {
                    let v = u16::from_le_bytes(self.take(2)?.try_into().expect("2 bytes")) as i64;
                    self.stack.push(Value::Int(v))
                }
                b'J' => {
                    let v = self.u32()? as i32 as i64;
                    self.stack.push(Value::Int(v))
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a {
                        self.u8()? as usize
                    } else {
                        self.u32()? as usize
                    };
                    let raw = self.take(n)?;
                    if n > 8 {
                        self.stack.push(Value::Opaque); // a long beyond i64; never a tensor field
                    } else {
                        let mut v: i64 = 0;
                        for (i, &b) in raw.iter().enumerate() {
                            v |= (b as i64) << (8 * i);
                        }
                        if n > 0 && n < 8 && raw[n - 1] & 0x80 != 0 {
                            v -= 1i64 << (8 * n);
                        }
                        self.stack.push(Value::Int(v));
                    }
                }
                b'G' => {
                    let v = f64::from_be_bytes(self.take(8)?.try_into().expect("8 bytes"));
                    self.stack.push(Value::Float(v))
                }
                b'I' | b'L' => {
                    let l = self.line()?;
                    let v = match l.trim_end_matches('L') {
                        "00" => Value::Bool(false),
                        "01" => Value::Bool(true),
                        s => s.parse().map(Value::Int).unwrap_or(Value::Opaque),
                    };
                    self.stack.push(v)
                }
                b'F' => {
                    let l = self.line()?;
                    self.stack
                        .push(l.parse().map(Value::Float).unwrap_or(Value::Opaque))
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    let v = self.str_val(n)?;
                    self.stack.push(v)
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let v = self.str_val(n)?;
                    self.stack.push(v)
                }
                0x8d => {
                    let n = u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")) as usize;
                    let v = self.str_val(n)?;
                    self.stack.push(v)
                }
                b'T' | b'U' | b'B' | b'C' | 0x8e => {
                    let n = match op {
                        b'T' | b'B' => self.u32()? as usize,
                        0x8e => {
                            u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")) as usize
                        }
                        _ => self.u8()? as usize,
                    };
                    let v = self.take(n)?.to_vec();
                    self.stack.push(if matches!(op, b'T' | b'U') {
                        Value::Str(String::from_utf8_lossy(&v).into_owned())
                    } else {
                        Value::Bytes(v)
                    })
                }
                b'c' => {
                    let m = self.line()?;
                    let n = self.line()?;
                    self.stack.push(Value::Global(Rc::new((m, n))))
                }
                0x93 => {
                    let n = self.pop()?;
                    let m = self.pop()?;
                    match (m, n) {
                        (Value::Str(m), Value::Str(n)) => {
                            self.stack.push(Value::Global(Rc::new((m, n))))
                        }
                        _ => return Err(self.err("STACK_GLOBAL needs two strings")),
                    }
                }
                b'q' => {
                    let i = self.u8()? as u32;
                    let v = self.top()?.clone();
                    self.memo.insert(i, v);
                }
                b'r' => {
                    let i = self.u32()?;
                    let v = self.top()?.clone();
                    self.memo.insert(i, v);
                }
                0x94 => {
                    let i = self.memo.len() as u32;
                    let v = self.top()?.clone();
                    self.memo.insert(i, v);
                }
                b'h' | b'j' => {
                    let i = if op == b'h' {
                        self.u8()? as u32
                    } else {
                        self.u32()?
                    };
                    let v = self
                        .memo
                        .get(&i)
                        .cloned()
                        .ok_or_else(|| self.err(format!("memo {i} unset")))?;
                    self.stack.push(v)
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::Tuple(Rc::new(items)))
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < n {
                        return Err(self.err("stack underflow"));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.stack.push(Value::Tuple(Rc::new(items)))
                }
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let v = self.top()?.clone();
                    self.stack.push(v)
                }
                b'a' => {
                    let v = self.pop()?;
                    if let Value::List(l) = self.top()? {
                        l.borrow_mut().push(v);
                    }
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    if let Value::List(l) = self.top()? {
                        l.borrow_mut().extend(items);
                    }
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    if let Value::Dict(d) = self.top()? {
                        d.borrow_mut().push((k, v));
                    }
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    if items.len() % 2 != 0 {
                        return Err(self.err("SETITEMS with an odd number of items"));
                    }
                    if let Value::Dict(d) = self.top()? {
                        let mut d = d.borrow_mut();
                        let mut it = items.into_iter();
                        while let (Some(k), Some(v)) = (it.next(), it.next()) {
                            d.push((k, v));
                        }
                    }
                }
                0x8f => self.stack.push(Value::List(Rc::default())), // EMPTY_SET, kept as a list
                0x90 => {
                    let items = self.pop_mark()?;
                    if let Value::List(l) = self.top()? {
                        l.borrow_mut().extend(items);
                    }
                }
                0x91 => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::Tuple(Rc::new(items)))
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let v = self.persistent(pid)?;
                    self.stack.push(v)
                }
                b'R' => {
                    let args = self.pop()?;
                    let f = self.pop()?;
                    let v = self.reduce(f, args)?;
                    self.stack.push(v)
                }
                0x81 | 0x92 => {
                    if op == 0x92 {
                        self.pop()?; // kwargs of NEWOBJ_EX
                    }
                    self.pop()?;
                    self.pop()?;
                    self.stack.push(Value::Opaque)
                }
                b'b' => {
                    // BUILD: set state on the object below; we keep the object as it is.
                    self.pop()?;
                }
                b'.' => return self.pop(),
                _ => return Err(self.err(format!("unsupported pickle opcode 0x{op:02x}"))),
            }
        }
    }

    fn persistent(&self, pid: Value) -> Result<Value, WeightsError> {
        // ('storage', <storage type global>, key, location, numel)
        let Value::Tuple(t) = pid else {
            return Err(self.err("persistent id is not a tuple"));
        };
        match (t.first(), t.get(1), t.get(2)) {
            (Some(Value::Str(kind)), Some(Value::Global(g)), Some(Value::Str(key)))
                if kind == "storage" =>
            {
                Ok(Value::Storage(Rc::new(StorageRef {
                    key: key.clone(),
                    dtype: storage_dtype(&g.1),
                    type_name: g.1.clone(),
                })))
            }
            _ => Err(self.err("persistent id is not ('storage', type, key, …)")),
        }
    }

    fn reduce(&self, f: Value, args: Value) -> Result<Value, WeightsError> {
        let Value::Global(g) = f else {
            return Ok(Value::Opaque);
        };
        let args = match args {
            Value::Tuple(t) => t,
            _ => return Ok(Value::Opaque),
        };
        match (g.0.as_str(), g.1.as_str()) {
            ("collections", "OrderedDict") => Ok(Value::Dict(Rc::default())),
            ("torch._utils", "_rebuild_tensor_v2") | ("torch._utils", "_rebuild_tensor") => {
                let storage = match args.first() {
                    Some(Value::Storage(s)) => s.clone(),
                    _ => return Err(self.err("_rebuild_tensor without a storage")),
                };
                let int = |v: Option<&Value>| match v {
                    Some(Value::Int(i)) if *i >= 0 => Some(*i as usize),
                    _ => None,
                };
                let ints = |v: Option<&Value>| match v {
                    Some(Value::Tuple(t)) => {
                        t.iter().map(|x| int(Some(x))).collect::<Option<Vec<_>>>()
                    }
                    _ => None,
                };
                let offset =
                    int(args.get(1)).ok_or_else(|| self.err("tensor offset is not an integer"))?;
                let shape = ints(args.get(2))
                    .ok_or_else(|| self.err("tensor size is not a tuple of ints"))?;
                let stride = ints(args.get(3))
                    .ok_or_else(|| self.err("tensor stride is not a tuple of ints"))?;
                Ok(Value::Tensor(Rc::new(TensorRef {
                    storage,
                    offset,
                    shape,
                    stride,
                })))
            }
            ("torch._utils", "_rebuild_parameter")
            | ("torch._utils", "_rebuild_parameter_with_state") => {
                Ok(args.first().cloned().unwrap_or(Value::Opaque))
            }
            _ => Ok(Value::Opaque),
        }
    }
}

fn dict_get<'v>(d: &'v [(Value, Value)], key: &str) -> Option<&'v Value> {
    d.iter()
        .find(|(k, _)| matches!(k, Value::Str(s) if s == key))
        .map(|(_, v)| v)
}

/// Reads a `torch.save` zip: a bare state dict, a legacy DDP state dict (`module.` prefixes,
/// `update.lmbda`), or a training checkpoint whose `model_state_dict` is the state dict.
pub(crate) fn read_pth(bytes: &[u8]) -> Result<StateDict, WeightsError> {
    let entries = read_zip(bytes)?;
    let pkl = entries
        .iter()
        .find(|e| e.name.ends_with("data.pkl") && e.name.matches('/').count() <= 1)
        .ok_or_else(|| WeightsError::BadZip {
            why: "no <archive>/data.pkl entry (not a torch.save file)".into(),
        })?;
    let prefix = &pkl.name[..pkl.name.len() - "data.pkl".len()];
    let byteorder = entries
        .iter()
        .find(|e| e.name == format!("{prefix}byteorder"));
    if byteorder.is_some_and(|bo| bo.data != b"little") {
        return Err(WeightsError::BadZip {
            why: "big-endian checkpoints are not supported".into(),
        });
    }
    let root = Unpickler {
        b: pkl.data,
        p: 0,
        stack: Vec::new(),
        memo: BTreeMap::new(),
    }
    .run()?;
    let Value::Dict(root) = root else {
        return Err(WeightsError::NotAStateDict);
    };
    let root = root.borrow();
    let (dict, format) = match dict_get(&root, "model_state_dict") {
        Some(Value::Dict(d)) => (d.clone(), SourceFormat::PthCheckpoint),
        Some(_) => return Err(WeightsError::NotAStateDict),
        None => (
            Rc::new(RefCell::new(root.clone())),
            SourceFormat::PthStateDict,
        ),
    };
    let storages: BTreeMap<&str, &[u8]> = entries
        .iter()
        .filter_map(|e| {
            e.name
                .strip_prefix(prefix)?
                .strip_prefix("data/")
                .map(|k| (k, e.data))
        })
        .collect();
    let mut tensors = BTreeMap::new();
    let mut buf = Vec::new();
    for (k, v) in dict.borrow().iter() {
        let Value::Str(key) = k else { continue };
        // Legacy checkpoints (network.md §8.1): drop `update.lmbda`, strip every DDP `module.`.
        if key.contains("update.lmbda") {
            continue;
        }
        let key = key.replace("module.", "");
        let Value::Tensor(t) = v else {
            return Err(WeightsError::NotATensor { key });
        };
        let dtype = t
            .storage
            .dtype
            .ok_or_else(|| WeightsError::UnsupportedDtype {
                key: key.clone(),
                dtype: t.storage.type_name.clone(),
            })?;
        let raw = storages
            .get(t.storage.key.as_str())
            .ok_or_else(|| WeightsError::BadZip {
                why: format!(
                    "{key}: storage data/{} is missing from the archive",
                    t.storage.key
                ),
            })?;
        let all_elems = raw.len() / dtype.size();
        let numel: usize = t.shape.iter().product();
        if t.shape.len() != t.stride.len() {
            return Err(WeightsError::BadPickle {
                at: 0,
                why: format!("{key}: size and stride ranks differ"),
            });
        }
        // Last element reached through the strides must lie inside the storage.
        let last = t.offset
            + t.shape
                .iter()
                .zip(&t.stride)
                .map(|(&n, &s)| n.saturating_sub(1) * s)
                .sum::<usize>();
        if numel > 0 && last >= all_elems {
            return Err(WeightsError::Truncated {
                key,
                need: (last + 1) * dtype.size(),
                have: raw.len(),
            });
        }
        decode_le(raw, dtype, &mut buf);
        let data = gather_strided(&buf, t.offset, &t.shape, &t.stride);
        tensors.insert(
            key,
            Tensor {
                shape: t.shape.clone(),
                dtype,
                data,
            },
        );
    }
    Ok(StateDict { tensors, format })
}

fn gather_strided(src: &[f32], offset: usize, shape: &[usize], stride: &[usize]) -> Vec<f32> {
    let numel: usize = shape.iter().product();
    let mut contiguous = true;
    let mut expect = 1;
    for (&n, &s) in shape.iter().zip(stride).rev() {
        if n > 1 && s != expect {
            contiguous = false;
        }
        expect *= n;
    }
    if contiguous {
        return src[offset..offset + numel].to_vec();
    }
    let mut out = Vec::with_capacity(numel);
    let mut idx = vec![0usize; shape.len()];
    for _ in 0..numel {
        out.push(src[offset + idx.iter().zip(stride).map(|(i, s)| i * s).sum::<usize>()]);
        for d in (0..shape.len()).rev() {
            idx[d] += 1;
            if idx[d] < shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_of_known_string() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }

    #[test]
    fn strided_gather_transposes() {
        // 2×3 stored column-major (stride (1, 2)).
        let src = [0.0, 3.0, 1.0, 4.0, 2.0, 5.0];
        assert_eq!(
            gather_strided(&src, 0, &[2, 3], &[1, 2]),
            vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
        );
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        for bytes in [
            &b"PK\x03\x04garbage"[..],
            b"",
            b"\x80\x02}q\x00.",
            b"{\"a\": 1}",
        ] {
            assert!(StateDict::from_bytes(bytes).is_err());
        }
    }
}
