fn main() {
    println!("fes-ilc: under construction");
}
