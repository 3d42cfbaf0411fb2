pub mod fakes;
pub mod streams;
