//! rosbag2 sqlite3 storage (`.db3`) read without SQLite: the file format (sqlite.org's "Database
//! File Format") is walked directly. Only what rosbag2 needs is read: the schema table on
//! page 1, the `topics` table (id, name, type, serialization_format) and the `messages` table
//! (id, topic_id, timestamp, data) in row order (rosbag2 inserts in receive order), through
//! table b-tree pages, overflow chains and the record format. Every page number, offset and
//! length is checked; a loop in the page graph is cut by a visit budget. A file with a write-
//! ahead log (`-wal`) that was never checkpointed is read as the main file holds it.
//!
//! Why not rusqlite: its `bundled` feature compiles the whole SQLite C library (minutes of
//! build per target on the project's 2-core machines) to read three tables; this is 300 lines
//! and fuzzable with the rest of the readers.

use std::collections::HashMap;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use crate::read::{Item, ReadError, Serialization, TopicInfo};

/// The file's first 16 bytes.
pub const MAGIC: &[u8] = b"SQLite format 3\0";

enum Source {
    File(File),
    Mem(Vec<u8>),
}

/// Streams the messages of a rosbag2 `.db3` file.
pub struct Db3Scanner {
    path: PathBuf,
    src: Source,
    page_size: usize,
    usable: usize,
    pages: u32,
    page: Vec<u8>,
    topics: HashMap<i64, TopicInfo>,
    /// Pages still to visit in the messages b-tree: (page, next cell index).
    stack: Vec<(u32, usize)>,
    budget: u64,
    payload: Vec<u8>,
    /// Bytes of pages read (for progress).
    pub(crate) offset: u64,
    done: bool,
}

fn varint(b: &[u8]) -> Option<(u64, usize)> {
    let mut v = 0u64;
    for i in 0..9 {
        let byte = *b.get(i)?;
        if i == 8 {
            return Some(((v << 8) | byte as u64, 9));
        }
        v = (v << 7) | (byte & 0x7F) as u64;
        if byte & 0x80 == 0 {
            return Some((v, i + 1));
        }
    }
    None
}

fn be_u16(b: &[u8], at: usize) -> Option<usize> {
    Some(u16::from_be_bytes(b.get(at..at + 2)?.try_into().ok()?) as usize)
}

fn be_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_be_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// One column value of a record.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Value<'a> {
    Null,
    Int(i64),
    Bytes(&'a [u8]),
}

/// The values of a record (row payload).
fn record(p: &[u8]) -> Option<Vec<Value<'_>>> {
    let (hlen, mut h) = varint(p)?;
    let hlen = usize::try_from(hlen).ok().filter(|&n| n <= p.len())?;
    let mut body = hlen;
    let mut out = Vec::new();
    while h < hlen {
        let (st, n) = varint(&p[h..hlen])?;
        h += n;
        let (len, v) = match st {
            0 => (0, Value::Null),
            1..=6 => {
                let len = [0, 1, 2, 3, 4, 6, 8][st as usize];
                let b = p.get(body..body + len)?;
                let mut x = if b[0] & 0x80 != 0 { -1i64 } else { 0 };
                for &byte in b {
                    x = (x << 8) | byte as i64;
                }
                (len, Value::Int(x))
            }
            7 => (8, Value::Null),
            8 => (0, Value::Int(0)),
            9 => (0, Value::Int(1)),
            n if n >= 12 => {
                let len = usize::try_from((n - 12) / 2).ok()?;
                (len, Value::Bytes(p.get(body..body.checked_add(len)?)?))
            }
            _ => return None,
        };
        body += len;
        out.push(v);
    }
    Some(out)
}

impl Db3Scanner {
    /// Opens a `.db3` file.
    pub fn open(path: &Path) -> Result<Db3Scanner, ReadError> {
        let file = File::open(path).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Db3Scanner::new(path, Source::File(file))
    }

    /// Reads a whole database held in memory (`head` are its first bytes, already read).
    pub fn from_reader(
        path: &Path,
        head: &[u8],
        mut rest: Box<dyn Read + Send>,
    ) -> Result<Db3Scanner, ReadError> {
        let mut all = head.to_vec();
        rest.read_to_end(&mut all).map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Db3Scanner::new(path, Source::Mem(all))
    }

    fn corrupt(&self, reason: impl Into<String>) -> ReadError {
        ReadError::Corrupt {
            path: self.path.clone(),
            offset: self.offset,
            reason: reason.into(),
        }
    }

    fn new(path: &Path, src: Source) -> Result<Db3Scanner, ReadError> {
        let mut s = Db3Scanner {
            path: path.to_path_buf(),
            src,
            page_size: 512,
            usable: 512,
            pages: 1,
            page: Vec::new(),
            topics: HashMap::new(),
            stack: Vec::new(),
            budget: 0,
            payload: Vec::new(),
            offset: 0,
            done: false,
        };
        let mut head = [0u8; 100];
        let n = s.read_at(0, &mut head)?;
        if n < 100 {
            return Err(ReadError::Truncated {
                path: s.path.clone(),
                offset: n as u64,
            });
        }
        if !head.starts_with(MAGIC) {
            return Err(s.corrupt("not an SQLite 3 database"));
        }
        s.page_size = match be_u16(&head, 16).unwrap_or(0) {
            1 => 65536,
            n if n >= 512 && n.is_power_of_two() => n,
            n => return Err(s.corrupt(format!("page size {n}"))),
        };
        s.usable = s.page_size.saturating_sub(head[20] as usize);
        if s.usable < 480 {
            return Err(s.corrupt("usable page size below 480"));
        }
        let len = s.len()?;
        s.pages = (len / s.page_size as u64).min(u32::MAX as u64) as u32;
        s.budget = s.pages as u64 * 4 + 16;
        // sqlite_master: type, name, tbl_name, rootpage, sql.
        let mut roots = HashMap::new();
        s.walk_table(1, |row, _| {
            if let (
                Some(Value::Bytes(b"table")),
                Some(Value::Bytes(name)),
                Some(Value::Int(root)),
            ) = (row.first(), row.get(1), row.get(3))
            {
                roots.insert(String::from_utf8_lossy(name).into_owned(), *root);
            }
        })?;
        let root = |name: &str| {
            roots
                .get(name)
                .and_then(|&r| u32::try_from(r).ok())
                .ok_or_else(|| ReadError::Corrupt {
                    path: path.to_path_buf(),
                    offset: 0,
                    reason: format!("no `{name}` table: not a rosbag2 sqlite3 bag"),
                })
        };
        let (topics_root, messages_root) = (root("topics")?, root("messages")?);
        let mut topics = HashMap::new();
        s.walk_table(topics_root, |row, rowid| {
            let text = |i: usize| match row.get(i) {
                Some(Value::Bytes(b)) => String::from_utf8_lossy(b).into_owned(),
                _ => String::new(),
            };
            let id = match row.first() {
                Some(Value::Int(v)) => *v,
                _ => rowid,
            };
            let format = text(3);
            topics.insert(
                id,
                TopicInfo {
                    topic: text(1),
                    type_name: text(2),
                    schema_encoding: String::new(),
                    schema: String::new(),
                    serialization: match format.as_str() {
                        "cdr" => Serialization::Cdr,
                        "ros1" => Serialization::Ros1,
                        _ => Serialization::Other,
                    },
                },
            );
        })?;
        s.topics = topics;
        s.stack.push((messages_root, 0));
        Ok(s)
    }

    fn len(&mut self) -> Result<u64, ReadError> {
        match &mut self.src {
            Source::Mem(v) => Ok(v.len() as u64),
            Source::File(f) => f
                .metadata()
                .map(|m| m.len())
                .map_err(|source| ReadError::Io {
                    path: self.path.clone(),
                    source,
                }),
        }
    }

    fn read_at(&mut self, at: u64, buf: &mut [u8]) -> Result<usize, ReadError> {
        match &mut self.src {
            Source::Mem(v) => {
                let start = (at.min(v.len() as u64)) as usize;
                let n = buf.len().min(v.len() - start);
                buf[..n].copy_from_slice(&v[start..start + n]);
                Ok(n)
            }
            Source::File(f) => {
                let io = |source| ReadError::Io {
                    path: self.path.clone(),
                    source,
                };
                f.seek(SeekFrom::Start(at)).map_err(io)?;
                let mut n = 0;
                while n < buf.len() {
                    match f.read(&mut buf[n..]) {
                        Ok(0) => break,
                        Ok(k) => n += k,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) => return Err(io(e)),
                    }
                }
                Ok(n)
            }
        }
    }

    /// Loads page `n` (1-based) into `buf`.
    fn load(&mut self, n: u32, buf: &mut Vec<u8>) -> Result<(), ReadError> {
        if n == 0 || n > self.pages {
            return Err(self.corrupt(format!("page {n} outside the file ({} pages)", self.pages)));
        }
        if self.budget == 0 {
            return Err(self.corrupt("page graph loops (visited more pages than the file has)"));
        }
        self.budget -= 1;
        buf.resize(self.page_size, 0);
        let at = (n as u64 - 1) * self.page_size as u64;
        let got = self.read_at(at, buf)?;
        if got < self.page_size {
            return Err(ReadError::Truncated {
                path: self.path.clone(),
                offset: at + got as u64,
            });
        }
        self.offset = self.offset.max(at + got as u64);
        Ok(())
    }

    /// The payload of the leaf cell at `cell` of `page` into `self.payload`; returns the rowid.
    fn cell_payload(&mut self, page: &[u8], cell: usize) -> Result<i64, ReadError> {
        let bad = |s: &Self| s.corrupt("malformed table leaf cell");
        let (size, a) = varint(page.get(cell..).unwrap_or(&[])).ok_or_else(|| bad(self))?;
        let (rowid, b) = varint(&page[cell + a..]).ok_or_else(|| bad(self))?;
        let start = cell + a + b;
        let size = usize::try_from(size).map_err(|_| bad(self))?;
        if size > 1 << 30 {
            return Err(self.corrupt(format!("row of {size} bytes")));
        }
        let u = self.usable;
        let x = u - 35;
        let local = if size <= x {
            size
        } else {
            let m = ((u - 12) * 32 / 255) - 23;
            let k = m + (size - m) % (u - 4);
            if k <= x { k } else { m }
        };
        self.payload.clear();
        let local_bytes = page.get(start..start + local).ok_or_else(|| bad(self))?;
        self.payload.extend_from_slice(local_bytes);
        if local < size {
            let mut next = be_u32(page, start + local).ok_or_else(|| bad(self))?;
            let mut buf = Vec::new();
            while self.payload.len() < size {
                self.load(next, &mut buf)?;
                next = be_u32(&buf, 0).unwrap_or(0);
                let take = (size - self.payload.len()).min(u - 4);
                self.payload.extend_from_slice(&buf[4..4 + take]);
                if self.payload.len() < size && next == 0 {
                    return Err(self.corrupt("overflow chain ends early"));
                }
            }
        }
        Ok(rowid as i64)
    }

    /// Page header offset and (kind, cell count, cell pointer array start, right pointer).
    fn header(&self, n: u32, page: &[u8]) -> Result<(u8, usize, usize, u32), ReadError> {
        let h = if n == 1 { 100 } else { 0 };
        let kind = *page.get(h).ok_or_else(|| self.corrupt("empty page"))?;
        let cells = be_u16(page, h + 3).unwrap_or(0);
        match kind {
            0x0D => Ok((kind, cells, h + 8, 0)),
            0x05 => Ok((kind, cells, h + 12, be_u32(page, h + 8).unwrap_or(0))),
            k => Err(self.corrupt(format!(
                "page {n}: not a table b-tree page (type 0x{k:02X})"
            ))),
        }
    }

    /// Visits every row of the table rooted at `root` (small tables only: topics, schema).
    fn walk_table(
        &mut self,
        root: u32,
        mut f: impl FnMut(&[Value<'_>], i64),
    ) -> Result<(), ReadError> {
        let mut stack = vec![(root, 0usize)];
        while let Some(r) = self.next_row(&mut stack)? {
            let payload = std::mem::take(&mut self.payload);
            let row = record(&payload).ok_or_else(|| self.corrupt("malformed record"))?;
            f(&row, r);
            self.payload = payload;
        }
        Ok(())
    }

    /// Advances a b-tree walk to the next row; its payload is left in `self.payload`.
    fn next_row(&mut self, stack: &mut Vec<(u32, usize)>) -> Result<Option<i64>, ReadError> {
        let mut page = std::mem::take(&mut self.page);
        let r = loop {
            let Some(&(n, i)) = stack.last() else {
                break Ok(None);
            };
            if stack.len() > 64 {
                break Err(self.corrupt("b-tree deeper than 64 levels"));
            }
            if let Err(e) = self.load(n, &mut page) {
                break Err(e);
            }
            // Loading costs budget; each row re-reads its page, so give back what a
            // well-formed walk spends per cell.
            self.budget += 1;
            let (kind, cells, ptrs, right) = match self.header(n, &page) {
                Ok(h) => h,
                Err(e) => break Err(e),
            };
            let top = stack.len() - 1;
            if kind == 0x0D {
                if i >= cells {
                    stack.pop();
                    continue;
                }
                stack[top].1 += 1;
                let Some(cell) = be_u16(&page, ptrs + 2 * i) else {
                    break Err(self.corrupt("cell pointer outside its page"));
                };
                break self.cell_payload(&page, cell).map(Some);
            }
            // Interior: children in key order, then the right-most pointer.
            if i > cells {
                stack.pop();
                continue;
            }
            stack[top].1 += 1;
            let child = if i == cells {
                right
            } else {
                match be_u16(&page, ptrs + 2 * i).and_then(|c| be_u32(&page, c)) {
                    Some(c) => c,
                    None => break Err(self.corrupt("interior cell outside its page")),
                }
            };
            self.budget = self.budget.saturating_sub(1);
            stack.push((child, 0));
        };
        self.page = page;
        r
    }

    /// Reads the next message and calls `f` with it. `Ok(None)` at the end.
    pub(crate) fn next_with<R>(
        &mut self,
        f: impl FnOnce(Item<'_>) -> R,
    ) -> Result<Option<R>, ReadError> {
        if self.done {
            return Ok(None);
        }
        let mut stack = std::mem::take(&mut self.stack);
        let row = self.next_row(&mut stack);
        self.stack = stack;
        let rowid = match row {
            Ok(Some(r)) => r,
            Ok(None) => {
                self.done = true;
                return Ok(None);
            }
            Err(e) => {
                self.done = true;
                return Err(e);
            }
        };
        let Some(values) = record(&self.payload) else {
            self.done = true;
            return Err(self.corrupt(format!("message row {rowid}: malformed record")));
        };
        let (Some(Value::Int(topic_id)), Some(Value::Int(ts)), Some(Value::Bytes(data))) =
            (values.get(1), values.get(2), values.get(3))
        else {
            self.done = true;
            return Err(self.corrupt(format!(
                "message row {rowid}: expected (id, topic_id, timestamp, data)"
            )));
        };
        let Some(topic) = self.topics.get(topic_id) else {
            self.done = true;
            return Err(self.corrupt(format!(
                "message row {rowid} on unknown topic id {topic_id}"
            )));
        };
        Ok(Some(f(Item::Message {
            topic,
            log_time_ns: (*ts).max(0) as u64,
            data,
        })))
    }

    /// The file being read.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }
}
