pub fn placeholder_until_written() {}

pub mod percolation;
