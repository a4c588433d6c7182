//! Finds the system libjpeg-turbo (`libturbojpeg`, 2.0 or newer) with pkg-config. When it is
//! there, `cfg(grifdata_turbojpeg)` turns on the fast JPEG path (`src/jpeg.rs`); when it is
//! not, the pure-Rust decoders are used and the build says how to get the fast one.
//! `GRIFDATA_NO_TURBOJPEG=1` builds without it even when it is installed (to test the
//! fallback).

fn main() {
    println!("cargo::rustc-check-cfg=cfg(grifdata_turbojpeg)");
    println!("cargo::rerun-if-env-changed=GRIFDATA_NO_TURBOJPEG");
    println!("cargo::rerun-if-env-changed=PKG_CONFIG_PATH");
    if std::env::var_os("GRIFDATA_NO_TURBOJPEG").is_some() {
        return;
    }
    match pkg_config::Config::new()
        .atleast_version("2.0")
        .probe("libturbojpeg")
    {
        Ok(_) => println!("cargo::rustc-cfg=grifdata_turbojpeg"),
        Err(_) => println!(
            "cargo::warning=libturbojpeg not found: JPEG frames use the pure-Rust decoder \
             (for the fast path: apt-get install libturbojpeg0-dev, then rebuild)"
        ),
    }
}
