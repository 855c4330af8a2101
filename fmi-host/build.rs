//! Compiles the FMI 2 logger shim: stable Rust cannot define a C-variadic
//! function, and FMUs log through `logger(env, name, status, category, fmt, ...)`.

fn main() {
    println!("cargo:rerun-if-changed=csrc/fmi2_logger.c");
    cc::Build::new()
        .file("csrc/fmi2_logger.c")
        .warnings(true)
        .extra_warnings(true)
        .compile("qrm_fmi2_logger");
}
