#![no_main]

use std::sync::Once;
use std::sync::atomic::{AtomicUsize, Ordering};

static HOOK: Once = Once::new();
static CAUGHT: AtomicUsize = AtomicUsize::new(0);

libfuzzer_sys::fuzz_target!(|bytes: &[u8]| {
    // `stpi_data::video` runs re_mp4 and rav1d under catch_unwind and turns their panics into
    // "the parser panicked" errors, by design; libfuzzer-sys's hook would abort on those too.
    // This hook lets them unwind to that catch (logging the first few), and aborts, as a
    // finding, on a panic in our own code, caught or not.
    HOOK.call_once(|| {
        std::panic::set_hook(Box::new(|info| {
            let ours = info
                .location()
                .is_some_and(|l| l.file().contains("stpi-data"));
            if ours {
                eprintln!("panic in stpi-data: {info}");
                std::process::abort();
            }
            if CAUGHT.fetch_add(1, Ordering::Relaxed) < 20 {
                eprintln!("panic caught by stpi_data::video: {info}");
            }
        }))
    });
    let _ = stpi_fuzz::data::mp4_av1(bytes);
});
