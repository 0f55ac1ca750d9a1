//! Order-preserving parallel building blocks of the lockstep phases: collect into buffers
//! kept from step to step (no per-step allocation, no serial concatenation), and visit the
//! agents of a round (strictly increasing ids) on all cores with disjoint mutable access.
//! Every result is the same on one thread and on many, and whatever the chunk size.

use rayon::prelude::*;
use std::ops::Range;

/// Chunks of a phase's index range: one per [`Parts::run`] call, each with its own buffers
/// `P` kept across calls (so a steady phase stops allocating after its first steps).
#[derive(Debug)]
pub struct Parts<P> {
    parts: Vec<P>,
    /// The index range of each used part, in order.
    ranges: Vec<Range<usize>>,
}

impl<P> Default for Parts<P> {
    fn default() -> Self {
        Parts {
            parts: Vec::new(),
            ranges: Vec::new(),
        }
    }
}

impl<P: Default + Send> Parts<P> {
    /// Split `0..n` into chunks of `grain` (one chunk unless `parallel`) and call
    /// `f(range, part)` for each, on all cores when `parallel`. `f` must leave in `part`
    /// only what its range produced (clear it first).
    pub fn run(
        &mut self,
        n: usize,
        grain: usize,
        parallel: bool,
        f: impl Fn(Range<usize>, &mut P) + Sync + Send,
    ) {
        self.plan(n, grain, parallel);
        let used = &mut self.parts[..self.ranges.len()];
        if parallel && used.len() > 1 {
            used.par_iter_mut()
                .zip(self.ranges.par_iter())
                .for_each(|(p, r)| f(r.clone(), p));
        } else {
            for (p, r) in used.iter_mut().zip(&self.ranges) {
                f(r.clone(), p);
            }
        }
    }

    /// Cut `0..n` into the chunks of a [`Parts::run_planned`] (as [`Parts::run`] does) and
    /// return them, so that the caller can hand each chunk its own destination.
    pub fn plan(&mut self, n: usize, grain: usize, parallel: bool) -> &[Range<usize>] {
        self.ranges.clear();
        let grain = if parallel { grain.max(1) } else { n.max(1) };
        let chunks = n.div_ceil(grain).max(1);
        self.ranges
            .extend((0..chunks).map(|c| c * grain..((c + 1) * grain).min(n)));
        if self.parts.len() < self.ranges.len() {
            self.parts.resize_with(self.ranges.len(), P::default);
        }
        &self.ranges
    }

    /// Call `f(range, part, dst)` for each chunk of the last [`Parts::plan`] with its
    /// destination (`dsts`, one per chunk, in order), on all cores when `parallel`.
    pub fn run_planned<D: Send>(
        &mut self,
        parallel: bool,
        dsts: Vec<D>,
        f: impl Fn(Range<usize>, &mut P, D) + Sync + Send,
    ) {
        assert_eq!(dsts.len(), self.ranges.len(), "one destination per chunk");
        let used = &mut self.parts[..self.ranges.len()];
        if parallel && used.len() > 1 {
            used.par_iter_mut()
                .zip(self.ranges.par_iter())
                .zip(dsts)
                .for_each(|((p, r), d)| f(r.clone(), p, d));
        } else {
            for ((p, r), d) in used.iter_mut().zip(&self.ranges).zip(dsts) {
                f(r.clone(), p, d);
            }
        }
    }

    /// The parts of the last [`Parts::run`], in index order.
    pub fn used(&self) -> &[P] {
        &self.parts[..self.ranges.len()]
    }
}

/// `out` set to the concatenation of `parts` (each viewed as a slice by `slice`), every
/// element passed through `map(part index, element)`; the copy runs on all cores when
/// `parallel`. `out`'s length is adjusted in place, so a steady phase neither allocates nor
/// writes an element twice beyond its growth.
pub fn concat_map<P, S, T>(
    out: &mut Vec<T>,
    parts: &[P],
    parallel: bool,
    slice: impl Fn(&P) -> &[S] + Sync,
    map: impl Fn(usize, &S) -> T + Sync,
) where
    P: Sync,
    S: Sync,
    T: Copy + Send,
{
    let total: usize = parts.iter().map(|p| slice(p).len()).sum();
    let Some(first) = parts
        .iter()
        .enumerate()
        .find_map(|(k, p)| slice(p).first().map(|s| map(k, s)))
    else {
        out.clear();
        return;
    };
    out.truncate(total);
    out.resize(total, first);
    let mut dst: Vec<(usize, &mut [T])> = Vec::with_capacity(parts.len());
    let mut rest = out.as_mut_slice();
    for (k, p) in parts.iter().enumerate() {
        let (head, tail) = std::mem::take(&mut rest).split_at_mut(slice(p).len());
        dst.push((k, head));
        rest = tail;
    }
    let copy = |(k, d): &mut (usize, &mut [T])| {
        for (o, s) in d.iter_mut().zip(slice(&parts[*k])) {
            *o = map(*k, s);
        }
    };
    if parallel && dst.len() > 1 {
        dst.par_iter_mut().for_each(copy);
    } else {
        dst.iter_mut().for_each(copy);
    }
}

/// For every `j`: `(visit.f)(state, (visit.id)(j), &mut dst[id(j)], &a[j], &mut b[j])`, where
/// the ids `id(0), id(1), …` are strictly increasing (every driver round is built in id order;
/// ids out of order panic on the split or the index). Halves of the round go to different
/// cores down to `visit.grain` requests, each leaf with a fresh `(visit.init)()` state
/// (scratch buffers). A few requests before request `j` is visited, `dst[id(j)]` is prefetched
/// and `(visit.ahead)(&a[j])` is called (to prefetch what the visit will read; `&|_| ()` for
/// nothing).
pub fn for_each_by_id<T, A, B, S, I, N, F, H>(
    dst: &mut [T],
    a: &[A],
    b: &mut [B],
    visit: &Visit<'_, I, N, F, H>,
) where
    T: Send,
    A: Sync,
    B: Send,
    I: Fn(usize) -> u32 + Sync,
    N: Fn() -> S + Sync,
    F: Fn(&mut S, u32, &mut T, &A, &mut B) + Sync,
    H: Fn(&A) + Sync,
{
    assert_eq!(a.len(), b.len(), "one output per request");
    let visit = Visit {
        grain: visit.grain.max(1),
        ..*visit
    };
    by_id(dst, 0, 0, a, b, &visit);
}

/// Above this many agents in a phase (or requests in a round), the work of the phase runs
/// on all cores.
pub const PARALLEL_FROM: usize = 4096;

/// How many requests ahead a visit asks for an agent's memory: the agents of a round are
/// sparse (beacons are a third of a large swarm), so the hardware prefetcher does not
/// see the pattern, and a record (~130 bytes) missed in cache is the largest cost of a
/// controller step in a large swarm.
pub(crate) const AHEAD: usize = 8;

/// A hint that `x` (every cache line it spans) will be read soon.
// the engine's one unsafe block: a cache hint
#[allow(unsafe_code)]
#[inline(always)]
pub fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let p = std::ptr::from_ref(x).cast::<i8>();
        let size = std::mem::size_of::<T>().max(1);
        // SAFETY: a prefetch is a hint with no effect on memory or on the program's
        // semantics, for any address (it never faults); `p` comes from a reference anyway.
        unsafe {
            for off in (0..size).step_by(64) {
                _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(off));
            }
            _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(size - 1));
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// What a [`for_each_by_id`] does at each request.
pub struct Visit<'a, I, N, F, H> {
    /// The agent id of request `j`.
    pub id: &'a I,
    /// The fewest requests a core is given (`usize::MAX`: one core).
    pub grain: usize,
    /// A leaf's fresh state (scratch buffers).
    pub init: &'a N,
    /// The visit of one request.
    pub f: &'a F,
    /// Called a few requests ahead (prefetching what the visit will read).
    pub ahead: &'a H,
}

// `..*visit` copies the references of a `Visit`.
impl<I, N, F, H> Clone for Visit<'_, I, N, F, H> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<I, N, F, H> Copy for Visit<'_, I, N, F, H> {}

/// [`for_each_by_id`] on the requests from `j0` on, whose agents' slots start at `base`.
fn by_id<T, A, B, S, I, N, F, H>(
    dst: &mut [T],
    base: usize,
    j0: usize,
    a: &[A],
    b: &mut [B],
    v: &Visit<'_, I, N, F, H>,
) where
    T: Send,
    A: Sync,
    B: Send,
    I: Fn(usize) -> u32 + Sync,
    N: Fn() -> S + Sync,
    F: Fn(&mut S, u32, &mut T, &A, &mut B) + Sync,
    H: Fn(&A) + Sync,
{
    if a.len() <= v.grain {
        let mut s = (v.init)();
        for (j, (x, y)) in a.iter().zip(b.iter_mut()).enumerate() {
            if j + AHEAD < a.len() {
                prefetch(&dst[(v.id)(j0 + j + AHEAD) as usize - base]);
                (v.ahead)(&a[j + AHEAD]);
            }
            let i = (v.id)(j0 + j);
            (v.f)(&mut s, i, &mut dst[i as usize - base], x, y);
        }
        return;
    }
    let mid = a.len() / 2;
    let cut = (v.id)(j0 + mid) as usize - base;
    let (lo, hi) = dst.split_at_mut(cut);
    let (a_lo, a_hi) = a.split_at(mid);
    let (b_lo, b_hi) = b.split_at_mut(mid);
    rayon::join(
        || by_id(lo, base, j0, a_lo, b_lo, v),
        || by_id(hi, base + cut, j0 + mid, a_hi, b_hi, v),
    );
}

/// `v` cut before each index of `cuts` (ascending, the first 0 or more): the runs
/// `v[cuts[k]..cuts[k + 1]]`, the last to the end (any part before `cuts[0]` is left out).
pub fn split_at_cuts<'a, T>(v: &'a mut [T], cuts: &[usize]) -> Vec<&'a mut [T]> {
    let mut out = Vec::with_capacity(cuts.len());
    let Some(&first) = cuts.first() else {
        return out;
    };
    let mut rest = &mut v[first..];
    for w in cuts.windows(2) {
        let (head, tail) = std::mem::take(&mut rest).split_at_mut(w[1] - w[0]);
        out.push(head);
        rest = tail;
    }
    out.push(rest);
    out
}

/// A vector collected in parallel chunks, with the chunks' buffers kept from step to step.
#[derive(Debug)]
pub struct Collected<T> {
    /// The collected values, in order.
    pub out: Vec<T>,
    parts: Parts<Vec<T>>,
}

impl<T> Default for Collected<T> {
    fn default() -> Self {
        Collected {
            out: Vec::new(),
            parts: Parts::default(),
        }
    }
}

impl<T: Copy + Send + Sync> Collected<T> {
    /// `out` set to the values `f(i)` that are `Some`, for `i` in `0..n` in order (worked
    /// out in chunks of `grain` on all cores when `parallel`).
    pub fn collect_some(
        &mut self,
        n: usize,
        grain: usize,
        parallel: bool,
        f: impl Fn(usize) -> Option<T> + Sync + Send,
    ) {
        self.parts.run(n, grain, parallel, |r, p| {
            p.clear();
            p.extend(r.filter_map(&f));
        });
        concat_map(&mut self.out, self.parts.used(), parallel, |p| p, |_, &x| x);
    }
}

/// A chunk of a [`Gathered`]: its records, each with its range of the chunk's own buffer.
type GatheredChunk<Q, T> = (Vec<(Q, (u32, u32))>, Vec<T>);

/// What a phase's receivers heard: one record `Q` per receiver holding its `(start, end)`
/// range of `buf`, gathered in parallel chunks whose buffers are kept from step to step.
#[derive(Debug)]
pub struct Gathered<Q, T> {
    /// One record per receiver, in order, each with its range of `buf`.
    pub out: Vec<Q>,
    /// The heard values of every receiver, concatenated.
    pub buf: Vec<T>,
    parts: Parts<GatheredChunk<Q, T>>,
}

impl<Q, T> Default for Gathered<Q, T> {
    fn default() -> Self {
        Gathered {
            out: Vec::new(),
            buf: Vec::new(),
            parts: Parts::default(),
        }
    }
}

impl<Q: Copy + Send + Sync, T: Copy + Send + Sync> Gathered<Q, T> {
    /// For each receiver `j` in `0..n`, `f(j, buf)` appends what it heard to `buf` and
    /// returns its record; `with_range(record, range)` gives the record holding its range
    /// of the concatenated `buf` (chunks are gathered apart, then placed one after another).
    pub fn gather(
        &mut self,
        n: usize,
        grain: usize,
        parallel: bool,
        f: impl Fn(usize, &mut Vec<T>) -> Q + Sync + Send,
        with_range: impl Fn(Q, (u32, u32)) -> Q + Sync,
    ) {
        self.parts.run(n, grain, parallel, |r, (q, b)| {
            q.clear();
            b.clear();
            for j in r {
                let a = b.len() as u32;
                let rec = f(j, b);
                q.push((rec, (a, b.len() as u32)));
            }
        });
        let used = self.parts.used();
        let mut offsets = Vec::with_capacity(used.len());
        let mut off = 0u32;
        for (_, b) in used {
            offsets.push(off);
            off += b.len() as u32;
        }
        let place = |k: usize, &(q, (a, e)): &(Q, (u32, u32))| {
            with_range(q, (a + offsets[k], e + offsets[k]))
        };
        concat_map(&mut self.out, used, parallel, |p| &p.0, place);
        concat_map(&mut self.buf, used, parallel, |p| &p.1, |_, &x| x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn evens_squared(n: usize, grain: usize, parallel: bool) -> Vec<u64> {
        let mut parts: Parts<Vec<u64>> = Parts::default();
        let mut out = vec![7; 3];
        for _ in 0..2 {
            parts.run(n, grain, parallel, |r, p| {
                p.clear();
                p.extend(r.filter(|i| i % 2 == 0).map(|i| (i * i) as u64));
            });
            concat_map(&mut out, parts.used(), parallel, |p| p, |_, &x| x);
        }
        out
    }

    #[test]
    fn a_chunked_collect_gives_the_serial_result_for_every_chunk_size() {
        let want: Vec<u64> = (0..1000).filter(|i| i % 2 == 0).map(|i| i * i).collect();
        for grain in [1, 3, 64, 999, 1000, 5000] {
            assert_eq!(evens_squared(1000, grain, true), want, "grain {grain}");
        }
        assert_eq!(evens_squared(1000, 7, false), want);
        assert!(evens_squared(0, 7, true).is_empty());
    }

    #[test]
    fn visiting_by_id_reaches_exactly_the_requested_slots_and_looks_ahead_only_at_them() {
        let ids: Vec<u32> = (0..1000).filter(|i| i % 7 != 3).collect();
        let a: Vec<u32> = ids.iter().map(|i| i * 10).collect();
        // leaves shorter and longer than the look-ahead distance
        for grain in [2, 64, 5000] {
            let seen = std::sync::Mutex::new(Vec::new());
            let mut dst = vec![0u32; 1000];
            let mut b = vec![0u32; ids.len()];
            let visit = Visit {
                id: &|j| ids[j],
                grain,
                init: &|| 1u32,
                f: &|one: &mut u32, _, t: &mut u32, x: &u32, y: &mut u32| {
                    *t = *x;
                    *y = *x + *one;
                },
                ahead: &|x: &u32| seen.lock().unwrap().push(*x),
            };
            for_each_by_id(&mut dst, &a, &mut b, &visit);
            for (i, &v) in dst.iter().enumerate() {
                assert_eq!(
                    v,
                    if i % 7 != 3 { i as u32 * 10 } else { 0 },
                    "grain {grain}"
                );
            }
            assert_eq!(b, a.iter().map(|x| x + 1).collect::<Vec<_>>());
            let mut seen = seen.into_inner().unwrap();
            seen.sort_unstable();
            seen.dedup();
            assert!(seen.iter().all(|x| a.binary_search(x).is_ok()));
            if grain > 8 {
                // all but the last few requests of each leaf are looked at
                assert!(seen.len() > a.len() / 2, "{} of {}", seen.len(), a.len());
            }
        }
    }
}
