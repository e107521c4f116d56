// Puts the fetched libmujoco folder into the RUNPATH of this package's tests, benches and examples,
// so they run without LD_LIBRARY_PATH (cargo overrides that variable; simulator.md §2.1).
// Every package whose own binaries link MuJoCo needs these lines.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
