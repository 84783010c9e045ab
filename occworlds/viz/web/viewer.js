// The occworlds 3D viewer: voxels as instanced cubes, a time slider, truth / forecast / errors modes,
// per-class toggles, the ego and its trajectories. The page's data is written by occworlds/viz/viewer.py.
"use strict";

(async function main() {
  const data = JSON.parse(document.getElementById("occ-data").textContent);
  const [X, Y, Z] = data.grid;
  const size = data.voxel_size;
  const state = { time: data.times.findIndex((t) => t.step === 0), mode: "truth", hidden: new Set() };
  if (state.time < 0) state.time = 0;

  // ---- the frames: deflated (X, Y, Z) uint8 ids, C order
  async function inflate(text) {
    const bytes = Uint8Array.from(atob(text), (c) => c.charCodeAt(0));
    const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate"));
    return new Uint8Array(await new Response(stream).arrayBuffer());
  }
  const grids = await Promise.all(data.grids.map(inflate));

  // ---- colours in three.js's working (linear) space, so that lit top faces show the palette exactly
  const linear = (hex) => new THREE.Color(hex);
  const classColour = new Map(data.classes.map((c) => [c.id, linear(c.colour)]));
  const errorColour = Object.fromEntries(Object.entries(data.errors).map(([k, v]) => [k, linear(v)]));

  // ---- the scene: z up, the ego at the origin facing +x, one metre per unit
  const view = document.getElementById("view");
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio);
  renderer.setClearColor(0xffffff);
  view.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  // Top faces lit by ambient + overhead = 1 (the palette's colour); sides by ambient + a low sun.
  // Intensities are in units of pi: three.js's Lambert reflectance is albedo / pi.
  scene.add(new THREE.AmbientLight(0xffffff, 0.55 * Math.PI));
  const overhead = new THREE.DirectionalLight(0xffffff, 0.45 * Math.PI);
  overhead.position.set(0, 0, 1);
  const sun = new THREE.DirectionalLight(0xffffff, 0.3 * Math.PI);
  sun.position.set(-0.8, -0.6, 0);
  scene.add(overhead, sun);
  const extent = Math.max(X, Y) * size;
  const camera = new THREE.PerspectiveCamera(40, 1, 0.1, extent * 10);
  camera.up.set(0, 0, 1);
  camera.position.set(-0.85 * extent, -0.65 * extent, 0.8 * extent);
  const controls = new THREE.OrbitControls(camera, renderer.domElement);
  controls.target.set(0, 0, data.ego.ground);
  controls.update();

  const cube = new THREE.BoxGeometry(1, 1, 1);
  const material = new THREE.MeshLambertMaterial({ color: 0xffffff });
  const world = new THREE.Group();
  scene.add(world);

  // ---- what a voxel shows in each mode: a colour, or null for nothing
  function colourer(time) {
    const truth = time.truth === null ? null : grids[time.truth];
    const forecast = time.forecast === null ? null : grids[time.forecast];
    const shown = (id) => id !== data.free && !state.hidden.has(id);
    const byClass = (grid) => (i) => (shown(grid[i]) ? classColour.get(grid[i]) : null);
    const errors = (i) => {
      const a = truth[i], b = forecast[i];
      if (a !== data.free && b !== data.free) {
        if (!shown(a)) return null;
        return a === b ? errorColour["correct"] : errorColour["wrong class"];
      }
      if (a !== data.free) return shown(a) ? errorColour["missed"] : null;
      if (b !== data.free) return shown(b) ? errorColour["false alarm"] : null;
      return null;
    };
    const first = truth || forecast;
    const note = [];
    let layers;
    if (state.mode === "errors" && truth && forecast) layers = [[errors, 0]];
    else if (state.mode === "both" && truth && forecast) layers = [[byClass(truth), -1], [byClass(forecast), 1]];
    else if (state.mode === "forecast" && forecast) layers = [[byClass(forecast), 0]];
    else if (state.mode === "truth" && truth) layers = [[byClass(truth), 0]];
    else {
      layers = [[byClass(first), 0]];
      note.push(truth ? "no forecast at this time: the observation is shown" : "no truth at this time: the forecast is shown");
    }
    return { layers, note: note.join(" ") };
  }

  // An instanced cube for every coloured voxel with a face to show (a neighbour not coloured, or the
  // grid's edge): the hidden inside of a building is never drawn.
  function voxels(colourOf, shift) {
    const n = X * Y * Z;
    const colours = new Array(n);
    for (let i = 0; i < n; i++) colours[i] = colourOf(i);
    const faces = [];
    for (let x = 0; x < X; x++) {
      for (let y = 0; y < Y; y++) {
        for (let z = 0; z < Z; z++) {
          const i = (x * Y + y) * Z + z;
          if (colours[i] === null) continue;
          const open =
            x === 0 || x === X - 1 || y === 0 || y === Y - 1 || z === 0 || z === Z - 1 ||
            colours[i - Y * Z] === null || colours[i + Y * Z] === null ||
            colours[i - Z] === null || colours[i + Z] === null || colours[i - 1] === null || colours[i + 1] === null;
          if (open) faces.push(i);
        }
      }
    }
    const mesh = new THREE.InstancedMesh(cube, material, Math.max(1, faces.length));
    mesh.count = faces.length;
    mesh.name = "voxels";
    const matrices = mesh.instanceMatrix.array;
    const rgb = new Float32Array(Math.max(1, faces.length) * 3);
    const offset = shift * (Y * size / 2 + 2); // side by side: truth left (+y), forecast right
    faces.forEach((i, n) => {
      const x = Math.floor(i / (Y * Z)), y = Math.floor(i / Z) % Y, z = i % Z;
      const m = n * 16; // column-major 4x4: a scale of one voxel, then the voxel's centre in metres
      matrices[m] = matrices[m + 5] = matrices[m + 10] = size;
      matrices[m + 12] = (x + 0.5) * size - (X * size) / 2;
      matrices[m + 13] = (y + 0.5) * size - (Y * size) / 2 - offset;
      matrices[m + 14] = (z + 0.5) * size;
      matrices[m + 15] = 1;
      const c = colours[i];
      rgb[n * 3] = c.r; rgb[n * 3 + 1] = c.g; rgb[n * 3 + 2] = c.b;
    });
    mesh.instanceColor = new THREE.InstancedBufferAttribute(rgb, 3);
    mesh.instanceMatrix.needsUpdate = true;
    mesh.computeBoundingSphere();
    return { mesh, offset };
  }

  function ego(offset, step) {
    const group = new THREE.Group();
    const [length, width, height] = data.ego.size;
    const box = new THREE.EdgesGeometry(new THREE.BoxGeometry(length, width, height));
    const outline = new THREE.LineSegments(box, new THREE.LineBasicMaterial({ color: 0x000000 }));
    outline.position.set(0, -offset, data.ego.ground + height / 2);
    group.add(outline);
    for (const path of Object.values(data.trajectories)) {
      const points = [[0, 0], ...path.points.slice(0, Math.max(0, step))];
      if (points.length < 2) continue;
      const lift = data.ego.ground + 0.3;
      const line = new THREE.BufferGeometry().setFromPoints(
        points.map(([f, l]) => new THREE.Vector3(f, l - offset, lift)));
      group.add(new THREE.Line(line, new THREE.LineBasicMaterial({ color: path.colour })));
      const dots = new THREE.InstancedMesh(cube, new THREE.MeshLambertMaterial({ color: path.colour }), points.length - 1);
      points.slice(1).forEach(([f, l], n) => {
        dots.setMatrixAt(n, new THREE.Matrix4().makeScale(0.35, 0.35, 0.35).setPosition(f, l - offset, lift));
      });
      group.add(dots);
    }
    return group;
  }

  // ---- drawing: rebuilt when the time, the mode or the classes change; rendered on demand
  const note = document.getElementById("note");
  function draw() {
    for (const child of [...world.children]) {
      world.remove(child);
      child.traverse((o) => { if (o.isInstancedMesh) o.dispose(); });
    }
    const time = data.times[state.time];
    const { layers, note: text } = colourer(time);
    for (const [colourOf, shift] of layers) {
      const { mesh, offset } = voxels(colourOf, shift);
      world.add(mesh, ego(offset, time.step));
    }
    note.textContent = text;
    document.getElementById("time-label").textContent = time.label;
    document.getElementById("errors").style.display = state.mode === "errors" ? "" : "none";
    render();
  }
  function render() {
    renderer.render(scene, camera);
  }
  function resize() {
    renderer.setSize(view.clientWidth, view.clientHeight);
    camera.aspect = view.clientWidth / Math.max(1, view.clientHeight);
    camera.updateProjectionMatrix();
    render();
  }
  controls.addEventListener("change", render);
  window.addEventListener("resize", resize);

  // ---- the panel
  document.getElementById("title").textContent = data.title;
  const slider = document.getElementById("time");
  slider.max = String(data.times.length - 1);
  if (data.times.length === 1) slider.parentElement.style.display = "none"; // one frame: no time to scrub
  slider.value = String(state.time);
  slider.addEventListener("input", () => { state.time = Number(slider.value); draw(); });
  window.addEventListener("keydown", (event) => {
    const step = { ArrowRight: 1, ArrowLeft: -1 }[event.key];
    if (!step || event.target === slider) return; // a focused slider steps itself
    state.time = Math.min(data.times.length - 1, Math.max(0, state.time + step));
    slider.value = String(state.time);
    draw();
  });
  for (const radio of document.querySelectorAll("input[name=mode]")) {
    radio.addEventListener("change", () => { state.mode = radio.value; draw(); });
  }
  function entry(parent, swatch, text) {
    const row = document.createElement("label");
    row.className = "row";
    row.append(swatch, document.createTextNode(text));
    parent.appendChild(row);
    return row;
  }
  function square(colour) {
    const s = document.createElement("span");
    s.className = "swatch";
    s.style.background = colour;
    return s;
  }
  for (const [name, colour] of Object.entries(data.errors)) entry(document.getElementById("errors"), square(colour), name);
  const paths = document.getElementById("paths");
  entry(paths, square("transparent"), "ego box");
  for (const [name, path] of Object.entries(data.trajectories)) {
    const line = document.createElement("span");
    line.className = "line";
    line.style.borderColor = path.colour;
    entry(paths, line, name);
  }
  const present = new Set();
  for (const grid of grids) for (let i = 0; i < grid.length; i++) present.add(grid[i]);
  const boxes = [];
  for (const c of data.classes.filter((c) => present.has(c.id))) {
    const box = document.createElement("input");
    box.type = "checkbox";
    box.checked = true;
    box.dataset.classId = String(c.id);
    box.addEventListener("change", () => {
      if (box.checked) state.hidden.delete(c.id); else state.hidden.add(c.id);
      draw();
    });
    boxes.push(box);
    entry(document.getElementById("classes"), box, "").append(square(c.colour), document.createTextNode(" " + c.name));
  }
  const setAll = (on) => () => {
    for (const box of boxes) box.checked = on;
    state.hidden = on ? new Set() : new Set(boxes.map((b) => Number(b.dataset.classId)));
    draw();
  };
  document.getElementById("all").addEventListener("click", setAll(true));
  document.getElementById("none").addEventListener("click", setAll(false));

  resize();
  draw();
  // For scripts (occworlds/viz/browser.py, benchmarks/viewer.py): the state, and a redraw and a render to time.
  const cubes = () => world.children.filter((o) => o.name === "voxels").reduce((n, mesh) => n + mesh.count, 0);
  window.occworldsViewer = { state, draw, render, cubes, camera };
  document.body.dataset.ready = "true"; // the first picture is drawn
})().catch((error) => {
  document.getElementById("note").textContent = "The viewer failed: " + error;
  throw error;
});
