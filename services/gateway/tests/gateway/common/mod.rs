pub mod app;
pub mod fakes;
pub mod streams;
