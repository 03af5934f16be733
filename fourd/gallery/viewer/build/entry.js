// The classes of three.js the fourd gallery page uses (fourd/gallery/static/gallery.js), bundled by build.sh into
// one classic script, ../three.min.js, that defines window.FOURD_THREE. Named imports only, so the bundler keeps
// just what these need.
import {
  AmbientLight, AnimationMixer, Box3, BufferAttribute, BufferGeometry, Color, DirectionalLight, DoubleSide, Group,
  HemisphereLight, MeshStandardMaterial, PerspectiveCamera, Points, PointsMaterial, SRGBColorSpace, Scene, Sphere,
  Vector3, WebGLRenderer,
} from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

window.FOURD_THREE = {
  AmbientLight, AnimationMixer, Box3, BufferAttribute, BufferGeometry, Color, DirectionalLight, DoubleSide, Group,
  HemisphereLight, MeshStandardMaterial, PerspectiveCamera, Points, PointsMaterial, SRGBColorSpace, Scene, Sphere,
  Vector3, WebGLRenderer, GLTFLoader, OrbitControls,
};
