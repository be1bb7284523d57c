//! LFM kernel (work in progress).
