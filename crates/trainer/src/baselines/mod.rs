//! The SyncMatch-style baseline training modes (being written).
