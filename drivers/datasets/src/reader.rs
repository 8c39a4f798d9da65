//! Streaming event readers for the HDF5 layouts of DSEC, TUM-VIE, VECtor, M3ED and MVSEC
//! (`shared/spec/datasets.md` §2.2, §3). Memory stays flat whatever the file size: events are
//! read in fixed-size hyperslabs ([`CHUNK_EVENTS`] rows) into buffers allocated once.

use std::path::{Path, PathBuf};

use events::{Event, Polarity};

use crate::Dataset;
use crate::error::{DatasetError, Result};
use crate::h5::{self, Column};

/// Rows read per hyperslab (per column). 64 Ki events ≈ 1 MiB of buffers for all columns.
pub const CHUNK_EVENTS: u64 = 1 << 16;

/// How the event columns are stored.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Columns {
    /// One 1-D dataset per field; `t` in integer microseconds (DSEC, TUM-VIE, VECtor, M3ED).
    Split {
        /// Column index dataset.
        x: String,
        /// Row index dataset.
        y: String,
        /// Time dataset (µs, relative to `t_offset` when there is one).
        t: String,
        /// Polarity dataset (0/1; anything above 0 is ON).
        p: String,
    },
    /// One `N×4` float64 dataset `[x, y, t, p]`, `t` in seconds, `p` ±1 (MVSEC).
    Rows(String),
}

/// Where one camera's events live inside an HDF5 file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct H5Layout {
    /// The event columns.
    pub columns: Columns,
    /// Per-millisecond index (`ms_to_idx`, M3ED `ms_map_idx`): entry `ms` is the first event
    /// with `t ≥ ms · 1000` µs (relative time).
    pub index: Option<String>,
    /// Microseconds to add to `t` (DSEC, VECtor `t_offset`); absent means 0.
    pub t_offset: Option<String>,
}

impl H5Layout {
    /// The DSEC layout (`events/{x,y,t,p}`, `ms_to_idx`, `t_offset`), also used by TUM-VIE
    /// (no `t_offset`) and VECtor.
    pub fn dsec() -> H5Layout {
        H5Layout {
            columns: Columns::Split {
                x: "events/x".into(),
                y: "events/y".into(),
                t: "events/t".into(),
                p: "events/p".into(),
            },
            index: Some("ms_to_idx".into()),
            t_offset: Some("t_offset".into()),
        }
    }

    /// M3ED: `prophesee/{side}/{x,y,t,p}` and `prophesee/{side}/ms_map_idx`, one file for both.
    pub fn m3ed(side: &str) -> H5Layout {
        let c = |f: &str| format!("prophesee/{side}/{f}");
        H5Layout {
            columns: Columns::Split {
                x: c("x"),
                y: c("y"),
                t: c("t"),
                p: c("p"),
            },
            index: Some(c("ms_map_idx")),
            t_offset: None,
        }
    }

    /// MVSEC: `davis/{side}/events`, `N×4` float64 rows `[x, y, t s, p ±1]`, no index.
    pub fn mvsec(side: &str) -> H5Layout {
        H5Layout {
            columns: Columns::Rows(format!("davis/{side}/events")),
            index: None,
            t_offset: None,
        }
    }
}

#[allow(clippy::large_enum_variant)] // one per open file
enum Cols {
    Split {
        x: Column<u16>,
        y: Column<u16>,
        t: Num,
        p: Num,
    },
    Rows(Column<f64>),
}

/// An integer value as i64 (time and polarity columns in their stored types).
trait AsI64: Copy {
    fn as_i64(self) -> i64;
}
macro_rules! as_i64 {
    ($($t:ty),*) => {$(impl AsI64 for $t {
        #[inline]
        fn as_i64(self) -> i64 {
            self as i64
        }
    })*};
}
as_i64!(u8, i8, u32, u64, i64);

/// A time or polarity column read in its stored integer type: HDF5's own type conversion
/// (u32 → i64, u8 → i8) costs more than the decompression, so we convert while building events.
enum Num {
    U8(Column<u8>),
    I8(Column<i8>),
    U32(Column<u32>),
    U64(Column<u64>),
    I64(Column<i64>),
}

impl Num {
    /// A time column: u32 and u64 as stored, anything else converted to i64 by HDF5.
    fn open_time(file: &hdf5::File, path: &Path, kind: Dataset, name: &str) -> Result<Num> {
        let dt = Self::dtype(file, path, kind, name)?;
        Ok(if dt.is::<u32>() {
            Num::U32(Column::open(file, path, kind, name, 1)?)
        } else if dt.is::<u64>() {
            Num::U64(Column::open(file, path, kind, name, 1)?)
        } else {
            Num::I64(Column::open(file, path, kind, name, 1)?)
        })
    }

    /// A polarity column: u8 as stored, anything else converted to i8 by HDF5.
    fn open_polarity(file: &hdf5::File, path: &Path, kind: Dataset, name: &str) -> Result<Num> {
        let dt = Self::dtype(file, path, kind, name)?;
        Ok(if dt.is::<u8>() {
            Num::U8(Column::open(file, path, kind, name, 1)?)
        } else {
            Num::I8(Column::open(file, path, kind, name, 1)?)
        })
    }

    fn dtype(file: &hdf5::File, path: &Path, kind: Dataset, name: &str) -> Result<hdf5::Datatype> {
        h5::dataset(file, path, kind, name)?
            .dtype()
            .map_err(|e| DatasetError::new(Some(kind), path, format!("dataset `{name}`: {e}")))
    }

    fn len(&self) -> u64 {
        match self {
            Num::U8(c) => c.len,
            Num::I8(c) => c.len,
            Num::U32(c) => c.len,
            Num::U64(c) => c.len,
            Num::I64(c) => c.len,
        }
    }

    fn read(&mut self, start: u64, count: u64) -> std::result::Result<(), String> {
        match self {
            Num::U8(c) => c.read(start, count),
            Num::I8(c) => c.read(start, count),
            Num::U32(c) => c.read(start, count),
            Num::U64(c) => c.read(start, count),
            Num::I64(c) => c.read(start, count),
        }
    }

    fn get(&mut self, i: u64) -> std::result::Result<i64, String> {
        match self {
            Num::U8(c) => c.get(i).map(AsI64::as_i64),
            Num::I8(c) => c.get(i).map(AsI64::as_i64),
            Num::U32(c) => c.get(i).map(AsI64::as_i64),
            Num::U64(c) => c.get(i).map(AsI64::as_i64),
            Num::I64(c) => c.get(i),
        }
    }
}

/// What one run of [`push_split`] met.
struct Pushed {
    last: i64,
    dropped: u64,
    /// Buffer index and time of an event earlier than its predecessor.
    bad: Option<(usize, i64)>,
}

/// Builds events from rows `range` of split columns (monomorphised per stored type pair).
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn push_split<T: AsI64, P: AsI64>(
    x: &[u16],
    y: &[u16],
    t: &[T],
    p: &[P],
    range: std::ops::Range<usize>,
    (w, h, off): (u16, u16, i64),
    mut last: i64,
    out: &mut Vec<Event>,
) -> Pushed {
    let mut dropped = 0;
    let (x, y, t, p) = (
        &x[range.clone()],
        &y[range.clone()],
        &t[range.clone()],
        &p[range.clone()],
    );
    for k in 0..t.len() {
        let tt = t[k].as_i64().saturating_add(off);
        if tt < last {
            return Pushed {
                last,
                dropped,
                bad: Some((range.start + k, tt)),
            };
        }
        last = tt;
        let (xx, yy) = (x[k], y[k]);
        if xx >= w || yy >= h {
            dropped += 1;
            continue;
        }
        out.push(Event::new(
            tt,
            xx,
            yy,
            Polarity::from_bit((p[k].as_i64() > 0) as u32),
        ));
    }
    Pushed {
        last,
        dropped,
        bad: None,
    }
}

/// Reads one camera's events from an HDF5 file in order, a hyperslab at a time.
pub struct H5EventReader {
    path: PathBuf,
    dataset: Dataset,
    cols: Cols,
    index: Option<Column<u64>>,
    t_offset_us: i64,
    len: u64,
    width: u16,
    height: u16,
    /// Index of the next event to deliver.
    pos: u64,
    /// First row held in the column buffers, and how many.
    chunk_start: u64,
    chunk_len: u64,
    last_t: i64,
    out_of_sensor: u64,
}

impl H5EventReader {
    /// Opens the events of `layout` in `path`; `width × height` is the sensor size (events
    /// outside it are dropped and counted).
    pub fn open(
        path: &Path,
        dataset: Dataset,
        layout: &H5Layout,
        width: u16,
        height: u16,
    ) -> Result<H5EventReader> {
        let file = h5::open_file(path, Some(dataset))?;
        let cols = match &layout.columns {
            Columns::Split { x, y, t, p } => Cols::Split {
                x: Column::open(&file, path, dataset, x, 1)?,
                y: Column::open(&file, path, dataset, y, 1)?,
                t: Num::open_time(&file, path, dataset, t)?,
                p: Num::open_polarity(&file, path, dataset, p)?,
            },
            Columns::Rows(name) => Cols::Rows(Column::open(&file, path, dataset, name, 4)?),
        };
        let len = match &cols {
            Cols::Split { x, y, t, p } => {
                let (tl, pl) = (t.len(), p.len());
                if !(x.len == y.len && y.len == tl && tl == pl) {
                    return Err(DatasetError::new(
                        Some(dataset),
                        path,
                        format!(
                            "event columns differ in length: x {}, y {}, t {}, p {}",
                            x.len, y.len, tl, pl
                        ),
                    ));
                }
                tl
            }
            Cols::Rows(r) => r.len,
        };
        let index = match &layout.index {
            Some(name) if h5::has_dataset(&file, name) => {
                Some(Column::<u64>::open(&file, path, dataset, name, 1)?)
            }
            _ => None,
        };
        let t_offset_us = match &layout.t_offset {
            Some(name) if h5::has_dataset(&file, name) => {
                let v = h5::read_all_i64(&file, path, dataset, name)?;
                *v.first().ok_or_else(|| {
                    DatasetError::new(Some(dataset), path, format!("`{name}` is empty"))
                })?
            }
            _ => 0,
        };
        Ok(H5EventReader {
            path: path.to_path_buf(),
            dataset,
            cols,
            index,
            t_offset_us,
            len,
            width,
            height,
            pos: 0,
            chunk_start: 0,
            chunk_len: 0,
            last_t: i64::MIN,
            out_of_sensor: 0,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Number of events in the file.
    pub fn len(&self) -> u64 {
        self.len
    }

    /// Whether the file holds no events.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The `t_offset` added to every stored time (0 when the file has none).
    pub fn t_offset_us(&self) -> i64 {
        self.t_offset_us
    }

    /// Whether the file has a per-millisecond index (seeks are then one lookup).
    pub fn has_index(&self) -> bool {
        self.index.is_some()
    }

    /// Index of the next event [`H5EventReader::read_into`] delivers.
    pub fn position(&self) -> u64 {
        self.pos
    }

    /// Whether every event was delivered.
    pub fn at_end(&self) -> bool {
        self.pos >= self.len
    }

    /// Events dropped so far because they lay outside the sensor; resets the count.
    pub fn take_out_of_sensor(&mut self) -> u64 {
        std::mem::take(&mut self.out_of_sensor)
    }

    fn err(&self, reason: impl Into<String>) -> DatasetError {
        DatasetError::new(Some(self.dataset), &self.path, reason)
    }

    /// Absolute time (µs, `t_offset` applied) of event `i`.
    pub fn time_at(&mut self, i: u64) -> Result<i64> {
        if i >= self.len {
            return Err(self.err(format!("event {i} is past the end ({} events)", self.len)));
        }
        let off = self.t_offset_us;
        let r = match &mut self.cols {
            Cols::Split { t, .. } => t.get(i).map(|v| v.saturating_add(off)),
            Cols::Rows(r) => r.read(i, 1).map(|()| secs_to_us(r.buf[2])),
        };
        // The column buffers were reused for a single row: the chunk is gone.
        self.chunk_len = 0;
        r.map_err(|e| self.err(e))
    }

    /// Absolute times of the first and last event, `None` for an empty file.
    pub fn time_range(&mut self) -> Result<Option<(i64, i64)>> {
        if self.len == 0 {
            return Ok(None);
        }
        Ok(Some((self.time_at(0)?, self.time_at(self.len - 1)?)))
    }

    /// Positions the reader at the first event with absolute time `≥ t_us`: one index lookup
    /// and at most a millisecond of events when the file has a per-ms index, a binary search
    /// over `t` otherwise.
    pub fn seek_us(&mut self, t_us: i64) -> Result<()> {
        let mut lo = 0u64;
        let mut hi = self.len;
        if let Some(index) = self.index.as_mut() {
            let rel = t_us.saturating_sub(self.t_offset_us);
            if rel > 0 && index.len > 0 {
                let ms = ((rel / 1000) as u64).min(index.len - 1);
                let v = index
                    .get(ms)
                    .map_err(|e| DatasetError::new(Some(self.dataset), &self.path, e))?;
                if v > self.len {
                    return Err(self.err(format!(
                        "index entry {ms} points at event {v}, past the {} events",
                        self.len
                    )));
                }
                lo = v;
                // The next entry bounds the search when the target ms is covered.
                if ms + 1 < index.len && (rel / 1000) as u64 == ms {
                    let w = index
                        .get(ms + 1)
                        .map_err(|e| DatasetError::new(Some(self.dataset), &self.path, e))?;
                    hi = w.clamp(lo, self.len);
                }
            }
        }
        // Binary search in [lo, hi) for the first t >= t_us.
        while lo < hi {
            let mid = lo + (hi - lo) / 2;
            if self.time_at(mid)? < t_us {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        self.pos = lo;
        self.chunk_len = 0;
        self.last_t = i64::MIN;
        Ok(())
    }

    fn fill(&mut self) -> Result<()> {
        let start = self.pos;
        let r = match &mut self.cols {
            Cols::Split { x, y, t, p } => x
                .read(start, CHUNK_EVENTS)
                .and_then(|()| y.read(start, CHUNK_EVENTS))
                .and_then(|()| t.read(start, CHUNK_EVENTS))
                .and_then(|()| p.read(start, CHUNK_EVENTS)),
            Cols::Rows(r) => r.read(start, CHUNK_EVENTS),
        };
        r.map_err(|e| self.err(e))?;
        self.chunk_start = start;
        self.chunk_len = CHUNK_EVENTS.min(self.len - start);
        Ok(())
    }

    /// Appends up to `max` events to `out` in file order and returns how many rows were
    /// consumed (0 at the end). Events outside the sensor are dropped (see
    /// [`H5EventReader::take_out_of_sensor`]). A time that goes backwards is an error naming
    /// the file, the dataset and the event index.
    pub fn read_into(&mut self, out: &mut Vec<Event>, max: usize) -> Result<u64> {
        let mut consumed = 0u64;
        while (consumed as usize) < max && self.pos < self.len {
            if self.pos < self.chunk_start || self.pos >= self.chunk_start + self.chunk_len {
                self.fill()?;
            }
            let i0 = (self.pos - self.chunk_start) as usize;
            let take = ((self.chunk_len as usize) - i0).min(max - consumed as usize);
            let (w, h, off) = (self.width, self.height, self.t_offset_us);
            let mut last = self.last_t;
            let mut dropped = 0u64;
            let mut bad: Option<(usize, i64)> = None;
            match &self.cols {
                Cols::Split { x, y, t, p } => {
                    let (xb, yb) = (&x.buf[..], &y.buf[..]);
                    let args = (w, h, off);
                    let r = i0..i0 + take;
                    let pushed = match (t, p) {
                        (Num::U32(t), Num::U8(p)) => {
                            push_split(xb, yb, &t.buf, &p.buf, r, args, last, out)
                        }
                        (Num::U32(t), Num::I8(p)) => {
                            push_split(xb, yb, &t.buf, &p.buf, r, args, last, out)
                        }
                        (Num::U64(t), Num::U8(p)) => {
                            push_split(xb, yb, &t.buf, &p.buf, r, args, last, out)
                        }
                        (Num::U64(t), Num::I8(p)) => {
                            push_split(xb, yb, &t.buf, &p.buf, r, args, last, out)
                        }
                        (Num::I64(t), Num::U8(p)) => {
                            push_split(xb, yb, &t.buf, &p.buf, r, args, last, out)
                        }
                        (Num::I64(t), Num::I8(p)) => {
                            push_split(xb, yb, &t.buf, &p.buf, r, args, last, out)
                        }
                        _ => unreachable!("time columns open as u32/u64/i64, polarities as u8/i8"),
                    };
                    last = pushed.last;
                    dropped = pushed.dropped;
                    bad = pushed.bad;
                }
                Cols::Rows(r) => {
                    for k in i0..i0 + take {
                        let row = &r.buf[4 * k..4 * k + 4];
                        let tt = secs_to_us(row[2]);
                        if tt < last {
                            bad = Some((k, tt));
                            break;
                        }
                        last = tt;
                        let (fx, fy) = (row[0], row[1]);
                        if !(fx >= 0.0 && fy >= 0.0 && fx < w as f64 && fy < h as f64) {
                            dropped += 1;
                            continue;
                        }
                        out.push(Event::new(
                            tt,
                            fx as u16,
                            fy as u16,
                            Polarity::from_bit((row[3] > 0.0) as u32),
                        ));
                    }
                }
            }
            self.out_of_sensor += dropped;
            if let Some((k, tt)) = bad {
                let idx = self.chunk_start + k as u64;
                return Err(self.err(format!(
                    "timestamps go backwards at event {idx}: {tt} µs after {last} µs"
                )));
            }
            self.last_t = last;
            self.pos += take as u64;
            consumed += take as u64;
        }
        Ok(consumed)
    }
}

/// Seconds (float) to whole microseconds, rounded to nearest.
fn secs_to_us(s: f64) -> i64 {
    (s * 1e6).round() as i64
}
