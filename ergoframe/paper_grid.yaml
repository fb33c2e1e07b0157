# The paper's experiment grid (Prabhakar et al. 2016, Figs. 2-7), read by `ergoframe reproduce`.
#
# Every image is drawn with every controller on every dynamics model, plus the extra cells;
# each cell is an ordinary run directory, out/runs/<image>-<controller>-<dynamics>. Names are
# registry names: a grid for other plugins is another file of this shape (--grid FILE).
robot: canvas
duration: 60.0            # s per drawing (--duration overrides)

images:                   # name: the source, as draw() takes it (text, sample or image)
  N: {text: N}
  portrait: {sample: portrait}
controllers: [cfec, eisac, pto]
dynamics: [single_integrator, double_integrator]   # the figures draw them as - and --
extra_cells:
  - {image: portrait, controller: eisac, dynamics: damped_spring, label: "Portrait, eisac on damped_spring"}

snapshots: [10.0, 30.0, 60.0]   # s: the drawing so far, one column each in the grid figures

letters:                  # Fig. 4d: is the drawn letter told from the others as it is drawn?
  cell: {image: N, controller: cfec, dynamics: single_integrator}
  drawn: N
  others: [J, L, M]
  coefficients: 20

# The paper's claims, judged on ε at the end of each cell. {image}, {dynamics} and {duration}
# in an id or text are filled in per cell; a claim whose cells did not run is left out.
claims:
  - kind: lowest              # this controller has the lowest ε among the grid's controllers
    id: "a:{image}:{dynamics}"
    text: "E-iSAC reaches the lowest ε at {duration} s ({image}, {dynamics})"
    controller: eisac
  - kind: ratio               # ε of `of` / ε of `to` is at least `at_least`, per image
    id: "b:{image}"
    text: "CFEC is clearly worse (≥ 1.5×) with the double than the single integrator ({image})"
    of: {controller: cfec, dynamics: double_integrator, label: double}
    to: {controller: cfec, dynamics: single_integrator, label: single}
    at_least: 1.5
  - kind: highest             # this controller has the highest ε, on the listed images
    id: "c:{dynamics}"
    text: "PTO is worst on the portrait ({dynamics})"
    controller: pto
    images: [portrait]
  - kind: reduction           # ε falls by at least `at_least` from time `since` to the end
    id: d
    # The paper does not say from when its 31.5 % is counted. From 0.1 s (where its plots
    # start) any controller gains orders of magnitude, so the claim is judged from 10 s.
    text: "E-iSAC on damped_spring reduces ε by ≥ 30 % in {duration} s (paper: 31.5 %; here from 10 s on)"
    cell: {image: portrait, controller: eisac, dynamics: damped_spring}
    since: 10.0
    also_since: 0.1           # reported beside it
    at_least: 0.30
