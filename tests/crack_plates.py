"""The reduced crack-branching plate the fracture, junction, adaptive and repartition tests share (importable from
every test module: pytest puts this folder, the root conftest's, on sys.path).

SPEC's plate (100 x 40 mm, 2 MPa) reduced to 40 x 16 mm with the notch to the centre (x = 0) and 4 MPa on the top
and bottom edges: the crack starts at 2.3 us and branches at 9.4-9.8 us, within the 12 us run.
"""

#: the plate, the notch and the run (no coupling keys, no load)
CRACK_PLATE = [
    "geometry.Lx=0.04",
    "geometry.Ly=0.016",
    "geometry.origin=[-0.02,-0.008]",
    "cracks=[{x0=-0.02,y0=0.0,x1=0.0,y1=0.0}]",
    "time.t_end=1.2e-5",
    "time.snapshot_times=[6e-6,1.2e-5]",
]
#: the step traction of 4 MPa on the top and bottom edges
LOAD_4MPA = "loading.tractions=[{edge='top',sigma=4e6},{edge='bottom',sigma=4e6}]"
#: the reduced plate with the fixed coupling interface 10 delta behind the notch tip (x_I = -10 mm)
REDUCED_CRACK = [*CRACK_PLATE, "coupling.x_interface=-0.01", LOAD_4MPA]
