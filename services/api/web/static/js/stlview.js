// The interactive 3D view of key.stl: three.js with STLLoader and OrbitControls (rotate, zoom,
// pan), rendered on demand. preserveDrawingBuffer lets tests and screenshots read the pixels.

import * as THREE from "three";
import { STLLoader } from "three/addons/STLLoader.js";
import { OrbitControls } from "three/addons/OrbitControls.js";

export function stlViewer(container, arrayBuffer) {
  const width = container.clientWidth || 480, height = container.clientHeight || 320;
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  renderer.setSize(width, height);
  renderer.setClearColor(0x11151c);
  renderer.domElement.className = "stl-canvas";
  renderer.domElement.setAttribute("role", "img");
  renderer.domElement.setAttribute("aria-label", "3D model of the key: drag to rotate, scroll to zoom, right-drag to pan");
  container.append(renderer.domElement);

  const scene = new THREE.Scene();
  const geometry = new STLLoader().parse(arrayBuffer);
  geometry.computeBoundingBox();
  geometry.computeVertexNormals();
  const box = geometry.boundingBox;
  const centre = box.getCenter(new THREE.Vector3());
  geometry.translate(-centre.x, -centre.y, -centre.z);
  const size = box.getSize(new THREE.Vector3());
  const mesh = new THREE.Mesh(geometry, new THREE.MeshStandardMaterial({ color: 0xc9ced6, metalness: 0.35, roughness: 0.45, flatShading: false }));
  scene.add(mesh);
  const edges = new THREE.LineSegments(new THREE.EdgesGeometry(geometry, 35), new THREE.LineBasicMaterial({ color: 0x3b4656 }));
  scene.add(edges);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x30343c, 1.6));
  const key = new THREE.DirectionalLight(0xffffff, 2.0);
  key.position.set(1, -1.5, 2);
  scene.add(key);
  const rim = new THREE.DirectionalLight(0x88aaff, 0.8);
  rim.position.set(-2, 1, -1);
  scene.add(rim);
  const grid = new THREE.GridHelper(Math.ceil(Math.max(size.x, size.y) / 5) * 5 + 10, Math.ceil(Math.max(size.x, size.y) / 5) + 2, 0x334155, 0x1e2633);
  grid.rotation.x = Math.PI / 2;
  grid.position.z = -size.z / 2 - 0.01;
  scene.add(grid);

  const radius = Math.max(size.x, size.y, size.z) * 0.75 || 10;
  const camera = new THREE.PerspectiveCamera(35, width / height, radius / 50, radius * 50);
  camera.up.set(0, 0, 1);
  camera.position.set(radius * 0.45, -radius * 1.45, radius * 1.05);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.enableDamping = false;
  controls.target.set(0, 0, 0);
  controls.update();

  let pending = false;
  const draw = () => {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => { pending = false; renderer.render(scene, camera); });
  };
  controls.addEventListener("change", draw);
  const ro = new ResizeObserver(() => {
    const w = container.clientWidth, hh = container.clientHeight;
    if (!w || !hh) return;
    renderer.setSize(w, hh);
    camera.aspect = w / hh;
    camera.updateProjectionMatrix();
    draw();
  });
  ro.observe(container);
  renderer.render(scene, camera);
  return {
    canvas: renderer.domElement,
    triangles: geometry.attributes.position.count / 3,
    size,
    dispose() {
      ro.disconnect();
      controls.dispose();
      geometry.dispose();
      renderer.dispose();
    },
  };
}
