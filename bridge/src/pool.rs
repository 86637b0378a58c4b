//! Send buffers that go back to their pool when zenoh is done with them, so a steady stream
//! allocates no payload-sized buffer per sample.

use std::sync::{Arc, Mutex, PoisonError};

/// A pool of byte buffers.
#[derive(Debug)]
pub struct Pool {
    free: Mutex<Vec<Vec<u8>>>,
    keep: usize,
}

impl Pool {
    /// A pool keeping up to `keep` free buffers.
    #[must_use]
    pub fn new(keep: usize) -> Arc<Pool> {
        Arc::new(Pool {
            free: Mutex::new(Vec::with_capacity(keep)),
            keep,
        })
    }

    /// A buffer from the pool (with the length and capacity it had), or a new empty one.
    #[must_use]
    pub fn take(self: &Arc<Self>) -> PooledBuf {
        let buf = self
            .free
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .pop()
            .unwrap_or_default();
        PooledBuf {
            buf,
            pool: Arc::clone(self),
        }
    }
}

/// A buffer on loan from a [`Pool`]; dropping it returns it.
#[derive(Debug)]
pub struct PooledBuf {
    buf: Vec<u8>,
    pool: Arc<Pool>,
}

impl PooledBuf {
    /// The buffer, to fill.
    pub fn vec_mut(&mut self) -> &mut Vec<u8> {
        &mut self.buf
    }

    /// Bytes in the buffer.
    #[must_use]
    pub fn len(&self) -> usize {
        self.buf.len()
    }

    /// Whether the buffer is empty.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }
}

impl AsRef<[u8]> for PooledBuf {
    fn as_ref(&self) -> &[u8] {
        &self.buf
    }
}

impl Drop for PooledBuf {
    fn drop(&mut self) {
        let mut free = self
            .pool
            .free
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        if free.len() < self.pool.keep {
            free.push(std::mem::take(&mut self.buf));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_come_back() {
        let pool = Pool::new(2);
        let mut a = pool.take();
        a.vec_mut().resize(1000, 7);
        let ptr = a.as_ref().as_ptr();
        drop(a);
        let b = pool.take();
        assert_eq!(b.as_ref().as_ptr(), ptr);
        assert_eq!(b.len(), 1000);
    }
}
