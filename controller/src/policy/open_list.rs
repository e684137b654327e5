//! The guide-path A*'s open list ([`super::guide_path`]): Dial's buckets
//! (Dial 1969, "Algorithm 360: shortest-path forest with topological
//! ordering") for a consistent heuristic, where no state pushed has an f
//! below the last one popped. A ring of [`RING`] buckets holds the f values
//! just ahead, each a list pushed in O(1). The bucket of the current f is
//! sorted once when the ring reaches it, into a stack with larger g, then
//! the smaller state, on top. A state pushed at the current f comes from
//! expanding the top, so its g is above every g left in the stack and it
//! goes on top at once (it is still sorted in, so the order holds for any
//! costs). So states come out in exactly the order of one binary heap over
//! (f, larger g, smaller state), the order the search was measured with,
//! without a heap's log-depth walk over the whole frontier. An f beyond the
//! ring (a path through a grid with many planned paths) waits in a binary
//! heap of its own until the ring reaches it.
//!
//! Measured on random:160:0.1, where a search expands about 20,000
//! states at 1,024 AGVs: the binary heap's pops were 40% of an
//! evaluation's CPU at 2,048 AGVs (README, "Guide-path search").

use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Buckets ahead of the current f (a power of two): a grid with its turn,
/// contraflow and aisle costs stays well within it.
pub const RING: u32 = 256;

const NONE: u32 = u32::MAX;

/// An entry of a ring bucket's list.
#[derive(Clone, Copy)]
struct Node {
    g: u32,
    state: u32,
    next: u32,
}

/// Monotone open list of (f, g, state) entries.
pub struct OpenList {
    /// The f being popped.
    f: u32,
    /// Entries of f, ascending: larger g, then the smaller state, last.
    current: Vec<(u32, Reverse<u32>)>,
    /// List heads by `f % RING`, for f in `f + 1 .. f + RING`.
    head: Vec<u32>,
    nodes: Vec<Node>,
    /// Entries in the ring's lists.
    in_ring: usize,
    /// Entries of f at or beyond `f + RING`.
    beyond: BinaryHeap<Reverse<(u32, Reverse<u32>, u32)>>,
}

impl OpenList {
    /// An empty list with room for `pushes` entries in each part.
    pub fn with_capacity(pushes: usize) -> OpenList {
        OpenList {
            f: 0,
            current: Vec::with_capacity(pushes),
            head: vec![NONE; RING as usize],
            nodes: Vec::with_capacity(pushes),
            in_ring: 0,
            beyond: BinaryHeap::with_capacity(pushes),
        }
    }

    /// Empties the list; the next pops start at `f`.
    pub fn clear(&mut self, f: u32) {
        self.f = f;
        self.current.clear();
        // Every ring entry is a node: without nodes every head is empty.
        if !self.nodes.is_empty() {
            self.head.fill(NONE);
        }
        self.nodes.clear();
        self.in_ring = 0;
        self.beyond.clear();
    }

    /// Adds an entry. `f` must not be below the last f popped (a
    /// consistent heuristic); an f below it is taken as that f.
    pub fn push(&mut self, f: u32, g: u32, state: u32) {
        debug_assert!(f >= self.f, "an f below the one popped: {f} < {}", self.f);
        if f <= self.f {
            let c = &mut self.current;
            c.push((g, Reverse(state)));
            let mut k = c.len() - 1;
            while k > 0 && c[k] < c[k - 1] {
                c.swap(k, k - 1);
                k -= 1;
            }
        } else if f - self.f < RING {
            let b = (f % RING) as usize;
            self.nodes.push(Node {
                g,
                state,
                next: self.head[b],
            });
            self.head[b] = (self.nodes.len() - 1) as u32;
            self.in_ring += 1;
        } else {
            self.beyond.push(Reverse((f, Reverse(g), state)));
        }
    }

    /// The entry of least f, larger g first, then the smaller state.
    pub fn pop(&mut self) -> Option<(u32, u32, u32)> {
        loop {
            if let Some((g, Reverse(state))) = self.current.pop() {
                return Some((self.f, g, state));
            }
            if self.in_ring > 0 {
                self.f += 1;
            } else {
                self.f = self.beyond.peek()?.0.0;
            }
            // Entries beyond the ring that it now reaches join it.
            while let Some(&Reverse((f, Reverse(g), state))) = self.beyond.peek() {
                if f - self.f >= RING {
                    break;
                }
                self.beyond.pop();
                self.push(f, g, state);
            }
            // The bucket of the new f becomes the current stack.
            let b = (self.f % RING) as usize;
            let mut k = std::mem::replace(&mut self.head[b], NONE);
            while k != NONE {
                let n = self.nodes[k as usize];
                self.current.push((n.g, Reverse(n.state)));
                self.in_ring -= 1;
                k = n.next;
            }
            self.current.sort_unstable();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64: a reproducible stream without a dependency.
    fn next(x: &mut u64) -> u64 {
        *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    #[test]
    fn pops_in_the_order_of_one_binary_heap_over_f_larger_g_smaller_state() {
        let mut seed = 7u64;
        let mut open = OpenList::with_capacity(16);
        for round in 0..200 {
            let start = (next(&mut seed) % 1_000) as u32;
            let mut heap = BinaryHeap::new();
            open.clear(start);
            let mut last = start;
            let (mut pushed, mut popped) = (0, 0);
            while popped < 400 {
                // Pushes never below the f last popped; steps of up to
                // twice the ring, so some wait beyond it.
                for _ in 0..next(&mut seed) % 4 {
                    let step = match next(&mut seed) % 10 {
                        0 => (next(&mut seed) % (2 * RING as u64)) as u32,
                        1..=4 => 0,
                        _ => (next(&mut seed) % 12) as u32,
                    };
                    let (f, g, s) = (
                        last + step,
                        (next(&mut seed) % 50) as u32,
                        (next(&mut seed) % 64) as u32,
                    );
                    heap.push(Reverse((f, u32::MAX - g, s)));
                    open.push(f, g, s);
                    pushed += 1;
                }
                let want = heap.pop().map(|Reverse((f, ng, s))| (f, u32::MAX - ng, s));
                let got = open.pop();
                assert_eq!(got, want, "round {round}, after {pushed} pushes");
                let Some((f, ..)) = got else { break };
                last = f;
                popped += 1;
            }
        }
    }

    #[test]
    fn an_empty_list_pops_nothing_and_a_far_f_is_reached() {
        let mut open = OpenList::with_capacity(4);
        open.clear(10);
        assert_eq!(open.pop(), None);
        open.push(10 + 5 * RING, 3, 1);
        open.push(10 + 5 * RING, 4, 2);
        open.push(11, 0, 9);
        assert_eq!(open.pop(), Some((11, 0, 9)));
        assert_eq!(open.pop(), Some((10 + 5 * RING, 4, 2)));
        assert_eq!(open.pop(), Some((10 + 5 * RING, 3, 1)));
        assert_eq!(open.pop(), None);
    }
}
