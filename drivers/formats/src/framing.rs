//! Word framing shared by the EVT 2.0/2.1, iniVation and fixed-record decoders: keeps a partial word
//! across chunk boundaries and never takes more words than the batch has room for.

use events::EventBatch;

/// The bytes of a partial `N`-byte word left at the end of a chunk.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Framer<const N: usize> {
    carry: [u8; N],
    len: usize,
}

impl<const N: usize> Default for Framer<N> {
    fn default() -> Self {
        Framer {
            carry: [0; N],
            len: 0,
        }
    }
}

impl<const N: usize> Framer<N> {
    /// Bytes of a partial word held.
    pub(crate) fn pending(&self) -> usize {
        self.len
    }

    /// Feeds `bytes`, calling `word` for each complete word while `out` has room for
    /// `max_events` more events. Returns the bytes consumed: all of them (a partial last word
    /// is kept here) unless the batch filled up first.
    #[inline(always)]
    pub(crate) fn feed(
        &mut self,
        bytes: &[u8],
        out: &mut EventBatch,
        max_events: usize,
        mut word: impl FnMut(&[u8; N], &mut EventBatch),
    ) -> usize {
        let cap = out.capacity();
        let mut pos = 0;
        if self.len > 0 {
            if out.events.len() + max_events > cap {
                return 0;
            }
            let need = (N - self.len).min(bytes.len());
            self.carry[self.len..self.len + need].copy_from_slice(&bytes[..need]);
            self.len += need;
            pos = need;
            if self.len < N {
                return pos;
            }
            self.len = 0;
            let w = self.carry;
            word(&w, out);
        }
        loop {
            let whole = (bytes.len() - pos) / N;
            if whole == 0 {
                break;
            }
            // As many words as the room left holds in the worst case, then no check per word.
            let take = whole.min(cap.saturating_sub(out.events.len()) / max_events);
            if take == 0 {
                return pos;
            }
            for w in bytes[pos..pos + take * N].chunks_exact(N) {
                let w: &[u8; N] = w.try_into().expect("chunks_exact yields N bytes");
                word(w, out);
            }
            pos += take * N;
        }
        let tail = &bytes[pos..];
        self.carry[..tail.len()].copy_from_slice(tail);
        self.len = tail.len();
        bytes.len()
    }
}
