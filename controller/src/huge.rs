//! Big flat tables in anonymous mappings advised for transparent huge
//! pages where the kernel has them.
//!
//! Each guided AGV reads its own guidance field at random every HR-step,
//! so with 4 KB pages nearly every such read is also a TLB miss (a 512 MB
//! field pool is 131,072 pages; the TLB holds a few thousand); 2 MB pages
//! cut that 512-fold. Measured on 10,000 AGVs on random:1000:0.1 (2,147
//! fields): the phase that reads every AGV's field took about a quarter
//! less time. The 4 MB grid tables (claim and zone owners) showed no gain
//! and stay plain vectors. Where the mapping fails a table is an ordinary
//! heap vector: the same values, without the advice.

use bytemuck::Pod;
use memmap2::MmapMut;
use std::ops::{Deref, DerefMut};

/// `len` values of a plain-data type, filled at start-up.
pub struct HugeVec<T: Pod> {
    store: Store<T>,
    len: usize,
}

enum Store<T> {
    /// Page aligned, so a view of any `T` of alignment up to 4 KB is aligned.
    Mapped(MmapMut),
    Heap(Vec<T>),
}

impl<T: Pod> HugeVec<T> {
    /// `len` copies of `fill`.
    pub fn new(len: usize, fill: T) -> HugeVec<T> {
        let bytes = len.max(1) * size_of::<T>();
        let store = match MmapMut::map_anon(bytes) {
            Ok(m) => {
                // Advice only: a kernel without huge pages keeps 4 KB ones.
                #[cfg(target_os = "linux")]
                let _ = m.advise(memmap2::Advice::HugePage);
                Store::Mapped(m)
            }
            Err(_) => Store::Heap(vec![fill; len]),
        };
        let mut v = HugeVec { store, len };
        v.fill(fill);
        v
    }
}

impl<T: Pod> Deref for HugeVec<T> {
    type Target = [T];
    #[inline]
    fn deref(&self) -> &[T] {
        match &self.store {
            Store::Mapped(m) => &bytemuck::cast_slice(&m[..])[..self.len],
            Store::Heap(v) => v,
        }
    }
}

impl<T: Pod> DerefMut for HugeVec<T> {
    #[inline]
    fn deref_mut(&mut self) -> &mut [T] {
        match &mut self.store {
            Store::Mapped(m) => &mut bytemuck::cast_slice_mut(&mut m[..])[..self.len],
            Store::Heap(v) => v,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_holds_its_values_mapped_or_on_the_heap() {
        let mut mapped = HugeVec::new(1001, u32::MAX);
        assert!(matches!(mapped.store, Store::Mapped(_)));
        let mut heap = HugeVec {
            store: Store::Heap(vec![u32::MAX; 1001]),
            len: 1001,
        };
        for t in [&mut mapped, &mut heap] {
            assert_eq!(t.len(), 1001);
            assert!(t.iter().all(|&w| w == u32::MAX));
            t[1000] = 7;
            assert_eq!(t[1000], 7);
        }
        assert_eq!(HugeVec::new(0, 0u64).len(), 0);
    }
}
