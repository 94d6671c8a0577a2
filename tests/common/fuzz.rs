//! The `fuzz!` macro of the readers' property tests (`#[path]`-included by
//! `mesh_io_fuzz.rs` and `solver_io_fuzz.rs`): each expects a `config()`
//! and `proptest::prelude::*` where it is used.

/// Property tests like `proptest!`'s, each printing how many inputs it
/// tried once all passed (`--nocapture` shows it). `PROPTEST_CASES` sets
/// the number of inputs per test (proptest applies it over [`config`]);
/// `deploy/soak.sh` runs them with many more.
macro_rules! fuzz {
    ($(#[test] fn $name:ident($($parm:pat in $strategy:expr),+ $(,)?) $body:block)*) => {$(
        #[test]
        fn $name() {
            let tried = std::sync::atomic::AtomicUsize::new(0);
            proptest!(config(), |($($parm in $strategy),+)| {
                tried.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                $body
            });
            eprintln!("{}: {} inputs tried, panics: 0", stringify!($name), tried.into_inner());
        }
    )*};
}
