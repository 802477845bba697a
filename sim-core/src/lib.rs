pub fn placeholder_until_written() {}

pub mod analysis;
pub mod percolation;
