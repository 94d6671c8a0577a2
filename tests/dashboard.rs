//! skeleton
use chromiumoxide::Browser;
#[test]
fn builds() { let _ = std::mem::size_of::<Option<Browser>>(); }
