//! Runs the simulator's own unit tests (beside the Python code) in the project's Python, so the
//! one test command covers both sides: expert success rates, labels, the worker loop.

#[test]
fn pato_sim_unit_tests_pass() {
    // The camera tests render through Mesa's EGL: installed here where it is missing, as the
    // console installs it.
    pato_sim_bridge::system_packages::spawn_renderer(&pato_sim_bridge::WorkerOptions::new("blocks", 0)).expect("the renderer starts");
    let out = pato_sim_bridge::python_env::python_command()
        .expect("the project's Python is available")
        .args(["-m", "unittest", "discover", "-s", "pato_sim/tests", "-t", "."])
        .current_dir(pato_sim_bridge::python_env::package_dir())
        .output()
        .expect("unittest runs");
    let report = String::from_utf8_lossy(&out.stderr);
    println!("{report}");
    assert!(out.status.success(), "pato_sim unit tests failed:\n{report}");
    assert!(report.contains("OK"), "unittest ran nothing:\n{report}");
}
