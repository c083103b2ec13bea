//! One file per panel. Each has a `ui` (or `show`) function drawing it
//! from and into the [`StationApp`](crate::app::StationApp).

pub mod characterize;
pub mod connection;
pub mod foxglove;
pub mod gains;
pub mod operate;
pub mod plots;
pub mod profile;
pub mod review;
pub mod status;
pub mod xy;
