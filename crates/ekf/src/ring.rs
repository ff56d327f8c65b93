//! A fixed-capacity ring whose slots are allocated once and reused in place.
//!
//! The filter's history holds one node per IMU interval, each several kB (a 23 × 23 covariance).
//! A `VecDeque` moves a node in on every push and out on every pop; this ring instead hands out the
//! slot of the element it drops (the oldest, when full) for the caller to overwrite field by
//! field, so nothing is moved, and it never allocates after construction.

/// A ring of at most `capacity` elements, oldest first.
#[derive(Debug)]
pub(crate) struct Ring<T> {
    slots: Vec<T>,
    /// Slot of the oldest element.
    head: usize,
    len: usize,
}

impl<T> Ring<T> {
    /// A ring of `capacity` slots, each filled with `blank()` (never read before being written).
    pub(crate) fn new(capacity: usize, blank: impl FnMut() -> T) -> Self {
        let mut slots = Vec::with_capacity(capacity);
        slots.resize_with(capacity, blank);
        Self {
            slots,
            head: 0,
            len: 0,
        }
    }

    /// Slots reserved at construction.
    pub(crate) fn capacity(&self) -> usize {
        self.slots.len()
    }

    pub(crate) fn len(&self) -> usize {
        self.len
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn slot(&self, i: usize) -> usize {
        let cap = self.slots.len().max(1);
        (self.head + i) % cap
    }

    /// Element `i` (0: the oldest).
    pub(crate) fn get(&self, i: usize) -> Option<&T> {
        if i < self.len {
            self.slots.get(self.slot(i))
        } else {
            None
        }
    }

    /// Element `i`, mutable.
    pub(crate) fn get_mut(&mut self, i: usize) -> Option<&mut T> {
        if i < self.len {
            let s = self.slot(i);
            self.slots.get_mut(s)
        } else {
            None
        }
    }

    pub(crate) fn front(&self) -> Option<&T> {
        self.get(0)
    }

    pub(crate) fn back(&self) -> Option<&T> {
        self.len.checked_sub(1).and_then(|i| self.get(i))
    }

    pub(crate) fn back_mut(&mut self) -> Option<&mut T> {
        self.len.checked_sub(1).and_then(|i| self.get_mut(i))
    }

    /// Forgets the oldest element (its slot is reused by a later push).
    pub(crate) fn pop_front(&mut self) {
        if self.len > 0 {
            self.head = self.slot(1);
            self.len -= 1;
        }
    }

    /// Forgets every element.
    pub(crate) fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
    }

    /// Appends a newest element and returns its slot, which still holds whatever it held before
    /// (the caller overwrites it); when full, the oldest element is dropped to make room. `None`
    /// only for a ring of capacity 0.
    pub(crate) fn push_back_slot(&mut self) -> Option<&mut T> {
        if self.slots.is_empty() {
            return None;
        }
        if self.len == self.slots.len() {
            self.pop_front();
        }
        self.len += 1;
        self.back_mut()
    }

    /// The elements, oldest first.
    pub(crate) fn iter(&self) -> impl DoubleEndedIterator<Item = &T> + ExactSizeIterator + '_ {
        (0..self.len).map(move |i| &self.slots[self.slot(i)]) // slot(i) < capacity
    }
}

impl<T> core::ops::Index<usize> for Ring<T> {
    type Output = T;

    /// Element `i`; panics if `i >= len` (as a slice does: indices come from the ring's own
    /// length, never from input).
    fn index(&self, i: usize) -> &T {
        assert!(i < self.len, "ring index {i} out of {}", self.len);
        &self.slots[self.slot(i)]
    }
}

impl<T> core::ops::IndexMut<usize> for Ring<T> {
    fn index_mut(&mut self, i: usize) -> &mut T {
        assert!(i < self.len, "ring index {i} out of {}", self.len);
        let s = self.slot(i);
        &mut self.slots[s]
    }
}

#[cfg(test)]
mod tests {
    use super::Ring;

    fn contents(r: &Ring<u32>) -> Vec<u32> {
        r.iter().copied().collect()
    }

    #[test]
    fn pushes_past_capacity_drop_the_oldest_and_reuse_its_slot() {
        let mut r = Ring::new(3, || 0u32);
        for v in 1..=5 {
            if let Some(slot) = r.push_back_slot() {
                *slot = v;
            }
        }
        assert_eq!(contents(&r), [3, 4, 5]);
        assert_eq!((r.len(), r.capacity()), (3, 3));
        assert_eq!(
            (r.front(), r.back(), r.get(1), r.get(3)),
            (Some(&3), Some(&5), Some(&4), None)
        );
        assert_eq!(r[2], 5);
        assert_eq!(r.iter().rposition(|&v| v <= 4), Some(1));
        // A pushed slot holds its previous content until overwritten (here: 3, the dropped one).
        assert_eq!(r.push_back_slot().copied(), Some(3));
    }

    #[test]
    fn pop_front_and_clear_keep_the_slots() {
        let mut r = Ring::new(2, || 7u32);
        assert!(r.is_empty() && r.back().is_none());
        r.pop_front(); // empty: nothing happens
        for v in [1, 2] {
            if let Some(slot) = r.push_back_slot() {
                *slot = v;
            }
        }
        r.pop_front();
        assert_eq!(contents(&r), [2]);
        if let Some(slot) = r.push_back_slot() {
            *slot = 9;
        }
        assert_eq!(contents(&r), [2, 9]);
        if let Some(v) = r.back_mut() {
            *v += 1;
        }
        assert_eq!(contents(&r), [2, 10]);
        r.clear();
        assert!(r.is_empty());
        assert_eq!(r.capacity(), 2);
    }

    #[test]
    fn a_ring_without_slots_refuses_pushes() {
        let mut r = Ring::new(0, || 0u32);
        assert!(r.push_back_slot().is_none());
        assert!(r.is_empty());
    }
}
