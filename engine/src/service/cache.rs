//! The last few prepared scenes by id, least recently used evicted first.

use std::sync::Arc;

/// A bounded least-recently-used map from scene ids to values.
#[derive(Debug)]
pub struct SceneCache<T> {
    capacity: usize,
    /// Most recently used last.
    entries: Vec<(String, Arc<T>)>,
}

impl<T> SceneCache<T> {
    /// A cache of at most `capacity` scenes (0 caches nothing).
    pub fn new(capacity: usize) -> Self {
        SceneCache {
            capacity,
            entries: Vec::new(),
        }
    }

    /// The value under `id`, now the most recently used.
    pub fn get(&mut self, id: &str) -> Option<Arc<T>> {
        let i = self.entries.iter().position(|(k, _)| k == id)?;
        let e = self.entries.remove(i);
        let v = e.1.clone();
        self.entries.push(e);
        Some(v)
    }

    /// Stores `value` under `id` (replacing an older one), evicting the least
    /// recently used entries beyond the capacity.
    pub fn insert(&mut self, id: String, value: Arc<T>) {
        self.entries.retain(|(k, _)| *k != id);
        if self.capacity == 0 {
            return;
        }
        self.entries.push((id, value));
        while self.entries.len() > self.capacity {
            self.entries.remove(0);
        }
    }

    /// Removes the value under `id`, if any.
    pub fn remove(&mut self, id: &str) {
        self.entries.retain(|(k, _)| k != id);
    }

    /// The most scenes kept.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// How many scenes are cached.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether no scene is cached.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evicts_the_least_recently_used() {
        let mut c = SceneCache::new(2);
        c.insert("a".into(), Arc::new(1));
        c.insert("b".into(), Arc::new(2));
        assert_eq!(c.get("a").as_deref(), Some(&1)); // b is now the oldest
        c.insert("c".into(), Arc::new(3));
        assert!(c.get("b").is_none());
        assert_eq!(c.get("a").as_deref(), Some(&1));
        assert_eq!(c.get("c").as_deref(), Some(&3));
        c.insert("a".into(), Arc::new(4));
        assert_eq!(c.len(), 2);
        assert_eq!(c.get("a").as_deref(), Some(&4));
        let mut none = SceneCache::new(0);
        none.insert("a".into(), Arc::new(1));
        assert!(none.get("a").is_none());
        assert!(none.is_empty());
    }
}
