//! The figures of a loading run, from plain SI series: [`metrics`] (levels
//! at constant targets, hold windows, step metrics, summaries), the
//! [`report`] of a recording (the same figures from an MCAP file alone),
//! [`compare`], two runs aligned level by level, and [`png_canvas`], the
//! PNG surface the plots are drawn on.

pub mod compare;
pub mod metrics;
pub mod png_canvas;
pub mod report;

/// The README's examples, compiled as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
