//! # tog-engine
//!
//! Orchestration of tog's task-oriented grasping pipelines.
