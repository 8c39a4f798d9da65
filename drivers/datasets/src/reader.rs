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
        t: Column<i64>,
        p: Column<i8>,
    },
    Rows(Column<f64>),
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
                t: Column::open(&file, path, dataset, t, 1)?,
                p: Column::open(&file, path, dataset, p, 1)?,
            },
            Columns::Rows(name) => Cols::Rows(Column::open(&file, path, dataset, name, 4)?),
        };
        let len = match &cols {
            Cols::Split { x, y, t, p } => {
                if !(x.len == y.len && y.len == t.len && t.len == p.len) {
                    return Err(DatasetError::new(
                        Some(dataset),
                        path,
                        format!(
                            "event columns differ in length: x {}, y {}, t {}, p {}",
                            x.len, y.len, t.len, p.len
                        ),
                    ));
                }
                t.len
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
                    for k in i0..i0 + take {
                        let tt = t.buf[k].saturating_add(off);
                        if tt < last {
                            bad = Some((k, tt));
                            break;
                        }
                        last = tt;
                        let (xx, yy) = (x.buf[k], y.buf[k]);
                        if xx >= w || yy >= h {
                            dropped += 1;
                            continue;
                        }
                        out.push(Event::new(
                            tt,
                            xx,
                            yy,
                            Polarity::from_bit((p.buf[k] > 0) as u32),
                        ));
                    }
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
