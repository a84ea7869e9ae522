//! # tog-eval
//!
//! The TD-TOG benchmark: COCO-extended annotation loading, trial
//! enumeration, and the paper's metrics.
