//! Row sources: where a batch of network inputs comes from.
//!
//! A learner's batch lives in several shared-memory samples (one per actor message) and a policy
//! input is concat(state, goal) gathered from two sections of each. Networks read their inputs
//! through [`Rows`] so they can consume such batches in place: the only copy is the one into the
//! network's own layer-0 activation cache, which the backward pass needs anyway.

/// A batch of `len()` rows of `width()` floats that can be copied out in ranges.
pub trait Rows: Sync {
    /// Floats per row.
    fn width(&self) -> usize;
    /// Number of rows.
    fn len(&self) -> usize;
    /// Whether there are no rows.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Copies rows `start..start + out.len() / width()` into `out`.
    fn copy_rows(&self, start: usize, out: &mut [f32]);
}

/// Rows stored contiguously, row-major.
#[derive(Clone, Copy)]
pub struct Dense<'a> {
    data: &'a [f32],
    width: usize,
}

impl<'a> Dense<'a> {
    /// `data` as rows of `width` (its length must be a multiple of `width`).
    pub fn new(data: &'a [f32], width: usize) -> Self {
        assert!(
            width > 0 && data.len().is_multiple_of(width),
            "dense rows: {} floats, width {width}",
            data.len()
        );
        Self { data, width }
    }
}

impl Rows for Dense<'_> {
    fn width(&self) -> usize {
        self.width
    }
    fn len(&self) -> usize {
        self.data.len() / self.width
    }
    fn copy_rows(&self, start: usize, out: &mut [f32]) {
        let a = start * self.width;
        out.copy_from_slice(&self.data[a..a + out.len()]);
    }
}

/// Rows stored as several contiguous parts one after another (e.g. one part per message).
#[derive(Clone, Default)]
pub struct Parts<'a> {
    parts: Vec<&'a [f32]>,
    width: usize,
    len: usize,
}

impl<'a> Parts<'a> {
    /// Parts of rows of `width`; each part's length must be a multiple of `width`.
    pub fn new(parts: Vec<&'a [f32]>, width: usize) -> Self {
        assert!(width > 0, "row width must be ≥ 1");
        for p in &parts {
            assert!(p.len().is_multiple_of(width), "part of {} floats, width {width}", p.len());
        }
        let len = parts.iter().map(|p| p.len() / width).sum();
        Self { parts, width, len }
    }

    /// One part holding everything.
    pub fn single(data: &'a [f32], width: usize) -> Self {
        Self::new(vec![data], width)
    }

    /// The parts, in row order.
    pub fn parts(&self) -> &[&'a [f32]] {
        &self.parts
    }

    /// Every row in order, borrowed in place.
    pub fn iter(&self) -> impl Iterator<Item = &'a [f32]> + '_ {
        self.parts.iter().flat_map(move |p| p.chunks_exact(self.width))
    }
}

impl Rows for Parts<'_> {
    fn width(&self) -> usize {
        self.width
    }
    fn len(&self) -> usize {
        self.len
    }
    fn copy_rows(&self, start: usize, out: &mut [f32]) {
        let mut skip = start * self.width;
        let mut filled = 0;
        for p in &self.parts {
            if filled == out.len() {
                break;
            }
            if skip >= p.len() {
                skip -= p.len();
                continue;
            }
            let take = (p.len() - skip).min(out.len() - filled);
            out[filled..filled + take].copy_from_slice(&p[skip..skip + take]);
            filled += take;
            skip = 0;
        }
        assert_eq!(filled, out.len(), "rows {start}.. out of range");
    }
}
