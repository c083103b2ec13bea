//! The core's rules with a clock advanced by hand.
