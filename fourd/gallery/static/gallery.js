/* fourd gallery page: plays every model of a run folder's index.html, from file:// with no network.
 *
 * One WebGL renderer (one context, off the page) draws every view on screen each frame and copies the picture into
 * the view's own 2D canvas, so a page of 200 views holds one WebGL context and each picture scrolls with its view.
 * The views of one card share a camera (drag one, all turn). A model is a small classic script beside the
 * page (gallery/models/<id>.js) that calls fourdGallery.register(id, kind, base64, meta); the page inserts it only
 * when its card comes near the screen (IntersectionObserver), and frees the models of cards far off screen beyond
 * config.liveModels. Each view element reports data-state: missing | idle | loading | loaded | error.
 * Needs window.FOURD_THREE (three.min.js) and the JSON config in #fd-config.
 */
(function () {
  'use strict';
  var THREE = window.FOURD_THREE;
  var THREE_DEG = Math.PI / 180;
  var pageStart = performance.now();   // when this script runs (after three.min.js), ms since navigation start
  var config = JSON.parse(document.getElementById('fd-config').textContent);
  var views = {};          // model id -> View
  var cards = [];
  var started = performance.now();
  var playing = true, pausedAt = 0, frameCount = 0, lastFrame = 0, maxGap = 0;
  var waiters = [];
  var renderer = null, loader = null, dpr = 1;
  var queue = [], inFlight = 0;

  function setState(view, state, text) {
    view.state = state;
    view.el.dataset.state = state;
    if (view.statusEl) view.statusEl.textContent = text || '';
  }

  function decode(b64) {
    if (Uint8Array.fromBase64) return Uint8Array.fromBase64(b64);
    var bin = atob(b64), out = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
    return out;
  }

  function color(role) {
    return new THREE.Color(config.colors[role] || config.colors.default);
  }

  // ---------------------------------------------------------------------------------------------- one view
  function View(el, card) {
    this.el = el;
    this.card = card;
    this.id = el.dataset.model;
    this.role = el.dataset.role || 'default';
    this.statusEl = el.querySelector('.fd-status');
    this.stage = el.querySelector('.fd-stage') || el;
    this.picture = document.createElement('canvas');
    this.picture.className = 'fd-picture';
    this.stage.insertBefore(this.picture, this.stage.firstChild);
    this.context = null;
    this.scene = null;
    this.mixer = null;
    this.points = null;
    this.radius = 0;
    this.script = null;
    this.drawn = 0;
    this.times = {};
    setState(this, 'idle', 'waiting to scroll into view');
  }

  View.prototype.request = function () {
    if (this.state !== 'idle') return;
    setState(this, 'loading', 'loading…');
    this.times = {requested: performance.now()};
    queue.push(this);
    pump();
  };

  // insert the model scripts of the queued views, nearest the screen first, config.parallelLoads at a time
  function pump() {
    queue = queue.filter(function (v) { return v.state === 'loading' && !v.script; });
    queue.sort(function (a, b) { return distance(a.stage) - distance(b.stage); });
    while (inFlight < config.parallelLoads && queue.length) {
      var view = queue.shift(), s = document.createElement('script');
      s.src = config.models[view.id];
      s.async = true;
      s.onerror = (function (v, src) { return function () { v.fail('cannot read ' + src); }; })(view, s.src);
      view.script = s;
      view.inFlight = true;
      inFlight++;
      document.body.appendChild(s);
    }
  }

  View.prototype.landed = function () {
    if (!this.inFlight) return;
    this.inFlight = false;
    inFlight--;
    pump();
  };

  View.prototype.fail = function (why) {
    this.landed();
    console.error('fourd gallery: model ' + this.id + ': ' + why);
    setState(this, 'error', why);
    settle();
  };

  View.prototype.makeScene = function (object, box) {
    var scene = new THREE.Scene();
    scene.add(new THREE.HemisphereLight(0xffffff, 0x8d8d99, 1.6));
    this.light = new THREE.DirectionalLight(0xffffff, 1.8);
    scene.add(this.light);
    var center = box.getCenter(new THREE.Vector3());
    this.radius = Math.max(box.getBoundingSphere(new THREE.Sphere()).radius, 1e-6);
    var holder = new THREE.Group();
    object.position.sub(center);   // every view is centred on its own sequence's box (all frames); scale is kept
    holder.add(object);
    scene.add(holder);
    this.scene = scene;
    this.times.loaded = performance.now();
    setState(this, 'loaded', '');
    settle();
  };

  // the exact box of a mesh over every frame: base positions plus each morph target's displacements (three's own
  // computeBoundingBox adds the targets' boxes to the base box, which can be several times too large)
  function meshBox(mesh) {
    var box = new THREE.Box3(), p = new THREE.Vector3();
    var base = mesh.geometry.attributes.position;
    var targets = (mesh.geometry.morphAttributes.position || []);
    var relative = mesh.geometry.morphTargetsRelative;
    for (var i = 0; i < base.count; i++) box.expandByPoint(p.fromBufferAttribute(base, i));
    targets.forEach(function (t) {
      for (var i = 0; i < t.count; i++) {
        p.fromBufferAttribute(t, i);
        if (relative) p.x += base.getX(i), p.y += base.getY(i), p.z += base.getZ(i);
        box.expandByPoint(p);
      }
    });
    return box.applyMatrix4(mesh.matrixWorld);
  }

  View.prototype.loadGlb = function (bytes) {
    var view = this;
    loader.parse(bytes.buffer, '', function (gltf) {
      if (view.state !== 'loading') return;   // freed while it was parsed
      var box = new THREE.Box3();
      gltf.scene.updateMatrixWorld(true);
      gltf.scene.traverse(function (o) {
        if (!o.isMesh) return;
        o.material = new THREE.MeshStandardMaterial({
          color: color(view.role), roughness: 0.7, metalness: 0.0, side: THREE.DoubleSide});
        o.frustumCulled = false;
        box.union(meshBox(o));
      });
      if (gltf.animations.length) {
        view.mixer = new THREE.AnimationMixer(gltf.scene);
        view.clip = gltf.animations[0];
        view.mixer.clipAction(view.clip).play();
      }
      view.makeScene(gltf.scene, box);
    }, function (err) { view.fail('unreadable GLB (' + (err && err.message || err) + ')'); });
  };

  View.prototype.loadPoints = function (bytes, meta) {
    var all = new Float32Array(bytes.buffer);
    var n = meta.count * 3;
    if (all.length !== meta.frames * n) return this.fail('point data of ' + all.length + ' floats, expected ' +
                                                         meta.frames + ' x ' + meta.count + ' x 3');
    var box = new THREE.Box3(), p = new THREE.Vector3();
    for (var i = 0; i < all.length; i += 3) box.expandByPoint(p.set(all[i], all[i + 1], all[i + 2]));
    var geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(all.slice(0, n), 3));
    var material = new THREE.PointsMaterial({color: color(this.role), sizeAttenuation: true});
    var points = new THREE.Points(geometry, material);
    points.frustumCulled = false;
    this.points = {object: points, all: all, n: n, frames: meta.frames, fps: meta.fps, shown: 0};
    this.makeScene(points, box);
  };

  View.prototype.register = function (kind, b64, meta) {
    this.landed();
    if (this.state !== 'loading') return;
    this.times.registered = performance.now();
    var bytes;
    try { bytes = decode(b64); } catch (e) { return this.fail('bad base64 payload (' + e.message + ')'); }
    if (kind === 'glb') this.loadGlb(bytes);
    else if (kind === 'points') this.loadPoints(bytes, meta);
    else this.fail('unknown model kind ' + kind);
  };

  View.prototype.update = function (t) {
    if (this.mixer) this.mixer.setTime(t % this.clip.duration);
    var pts = this.points;
    if (pts) {
      var k = pts.frames > 1 ? Math.floor(t * pts.fps) % pts.frames : 0;
      if (k !== pts.shown) {
        var attr = pts.object.geometry.attributes.position;
        attr.array.set(pts.all.subarray(k * pts.n, (k + 1) * pts.n));
        attr.needsUpdate = true;
        pts.shown = k;
      }
      // points of world size pointSize * radius: three projects a size as size * (buffer height / 2) / depth,
      // with no field of view
      pts.object.material.size = config.pointSize * this.radius / Math.tan(THREE_DEG * config.fov / 2);
    }
  };

  /** Draw at time t, r.width x r.height CSS pixels, with the card's turn and zoom, into the view's own canvas. */
  View.prototype.draw = function (t, r) {
    var w = Math.max(1, Math.round(r.width * dpr)), h = Math.max(1, Math.round(r.height * dpr));
    var buffer = renderer.domElement;
    if (buffer.width !== w || buffer.height !== h) renderer.setSize(w, h, false);
    if (this.picture.width !== w || this.picture.height !== h) {
      this.picture.width = w;
      this.picture.height = h;
      this.context = null;
    }
    this.update(t);
    var unit = this.card.camera, cam = this.card.viewCamera;
    cam.position.copy(unit.position).multiplyScalar(this.radius);   // the card's camera is for a unit sphere
    cam.quaternion.copy(unit.quaternion);
    cam.near = unit.near * this.radius;
    cam.far = unit.far * this.radius;
    cam.aspect = r.width / r.height;
    cam.updateProjectionMatrix();
    this.light.position.copy(cam.position);
    renderer.render(this.scene, cam);
    var ctx = this.context || (this.context = this.picture.getContext('2d'));
    ctx.clearRect(0, 0, w, h);
    ctx.drawImage(buffer, 0, 0);   // the drawing buffer is still whole within this task
    if (!this.drawn++) this.times.drawn = performance.now();
  };

  View.prototype.free = function () {
    if (this.scene) {
      this.scene.traverse(function (o) {
        if (o.geometry) o.geometry.dispose();
        if (o.material) o.material.dispose();
      });
    }
    this.landed();
    if (this.script && this.script.parentNode) this.script.parentNode.removeChild(this.script);
    this.scene = this.mixer = this.points = this.script = this.clip = this.context = null;
    this.picture.width = this.picture.height = 0;   // frees its pixels
    this.drawn = 0;
    setState(this, 'idle', 'freed (off screen)');
  };

  // ---------------------------------------------------------------------------------------------- one card
  function Card(el) {
    this.el = el;
    this.near = false;
    this.lastNear = 0;
    var box = el.querySelector('.fd-views');
    this.camera = new THREE.PerspectiveCamera(config.fov, 1, 0.01, 100);
    this.viewCamera = new THREE.PerspectiveCamera(config.fov, 1, 0.01, 100);
    this.controls = new THREE.OrbitControls(this.camera, box);
    this.controls.enableZoom = false;   // a wheel over a view scrolls the page until the view is clicked
    this.controls.enablePan = false;
    var card = this;
    box.addEventListener('pointerdown', function () { card.controls.enableZoom = true; });
    box.addEventListener('pointerleave', function () { card.controls.enableZoom = false; });
    box.addEventListener('dblclick', function () { card.fit(); });
    this.views = [];
    var els = el.querySelectorAll('.fd-view[data-model]');
    for (var i = 0; i < els.length; i++) {
      var v = new View(els[i], this);
      this.views.push(v);
      views[v.id] = v;
    }
    this.fit();
  }

  /** The starting view: the camera at config.cameraDirection, as far as fits a unit sphere; each view scales it by
   * its own sequence's radius, so the views of a card turn and zoom together while each fills its square. */
  Card.prototype.fit = function () {
    var dist = config.margin / Math.sin(THREE_DEG * config.fov / 2);
    var dir = new THREE.Vector3(config.cameraDirection[0], config.cameraDirection[1], config.cameraDirection[2]);
    this.camera.position.copy(dir.normalize().multiplyScalar(dist));
    this.camera.near = dist / 100;
    this.camera.far = dist * 100;
    this.controls.target.set(0, 0, 0);
    this.controls.update();
  };

  // ---------------------------------------------------------------------------------------------- loading
  function loadedCount() {
    var n = 0;
    for (var id in views) if (views[id].state === 'loaded' || views[id].state === 'loading') n++;
    return n;
  }

  function evict() {
    var over = loadedCount() - config.liveModels;
    if (over <= 0) return;
    var far = cards.filter(function (c) { return !c.near; }).sort(function (a, b) { return a.lastNear - b.lastNear; });
    for (var i = 0; i < far.length && over > 0; i++) {
      far[i].views.forEach(function (v) {
        if (over > 0 && (v.state === 'loaded' || v.state === 'loading')) { v.free(); over--; }
      });
    }
  }

  // pixels between an element and the window (0 when they overlap)
  function distance(el) {
    var r = el.getBoundingClientRect();
    return Math.max(0, r.top - window.innerHeight, -r.bottom, r.left - window.innerWidth, -r.right);
  }

  function onScreen(el) {
    var r = el.getBoundingClientRect();
    return r.bottom > 0 && r.right > 0 && r.top < window.innerHeight && r.left < window.innerWidth && r.width > 0;
  }

  /** Counts of the views and, for each view on screen, its id, role, state, rectangle and whether it moves. */
  function status() {
    var s = {started: pageStart, views: 0, onScreen: 0, loaded: 0, loadedOnScreen: 0, errors: [], notLoaded: [], frames: frameCount,
             maxFrameGapMs: maxGap, missing: document.querySelectorAll('.fd-view[data-state="missing"]').length,
             states: {}, screen: []};
    for (var id in views) {
      var v = views[id];
      s.views++;
      s.states[v.state] = (s.states[v.state] || 0) + 1;
      if (v.state === 'loaded') s.loaded++;
      if (v.state === 'error') s.errors.push(id + ': ' + v.statusEl.textContent);
      if (onScreen(v.stage)) {
        s.onScreen++;
        var r = v.stage.getBoundingClientRect();
        s.screen.push({id: id, role: v.role, state: v.state, drawn: v.drawn,
                       rect: [r.left, r.top, r.width, r.height],
                       whole: r.top >= 0 && r.left >= 0 && r.bottom <= window.innerHeight && r.right <= window.innerWidth,
                       moves: !!(v.clip || (v.points && v.points.frames > 1)), times: v.times});
        if (v.state === 'loaded' && v.drawn > 0) s.loadedOnScreen++;
        else s.notLoaded.push(id + ' (' + v.state + ')');
      }
    }
    return s;
  }

  // resolve the waiters of settled() whose views on screen are all drawn (or failed) in two frames since the call
  function settle() {
    var keep = [];
    waiters.forEach(function (w) {
      var s = status();
      var busy = frameCount < w.frame + 2 ||
        s.notLoaded.some(function (x) { return /\((idle|loading|loaded)\)$/.test(x); });
      if (!busy || performance.now() > w.deadline) w.resolve(s); else keep.push(w);
    });
    waiters = keep;
  }

  // ---------------------------------------------------------------------------------------------- drawing
  function frame(now) {
    requestAnimationFrame(frame);
    if (lastFrame) maxGap = Math.max(maxGap, now - lastFrame);
    lastFrame = now;
    var w = window.innerWidth, h = window.innerHeight;
    var t = (playing ? now - started : pausedAt) / 1000;
    for (var c = 0; c < cards.length; c++) {
      var card = cards[c];
      if (!card.near) continue;
      for (var i = 0; i < card.views.length; i++) {
        var v = card.views[i];
        if (!v.scene) continue;
        var r = v.stage.getBoundingClientRect();
        if (r.bottom < 0 || r.top > h || r.right < 0 || r.left > w) continue;
        v.draw(t, r);
      }
    }
    frameCount++;
    if (waiters.length) settle();
  }

  function togglePlay() {
    if (playing) pausedAt = performance.now() - started;
    else started = performance.now() - pausedAt;
    playing = !playing;
    var b = document.getElementById('fd-play');
    if (b) b.textContent = playing ? 'Pause' : 'Play';
  }

  // config.antialias: true | false | "auto" (on, unless WebGL runs in software, where multisampling costs most)
  function antialias(setting) {
    if (setting !== 'auto') return !!setting;
    var gl = document.createElement('canvas').getContext('webgl2');
    if (!gl) return false;
    var info = gl.getExtension('WEBGL_debug_renderer_info');
    var name = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)) : '';
    var lose = gl.getExtension('WEBGL_lose_context');
    if (lose) lose.loseContext();
    return !/swiftshader|llvmpipe|software/i.test(name);
  }

  function noWebGL(why) {
    var banner = document.getElementById('fd-banner');
    banner.textContent = 'No WebGL in this browser (' + why + '): the frame strips below still show every sequence.';
    banner.hidden = false;
    for (var id in views) setState(views[id], 'error', 'no WebGL');
  }

  // ---------------------------------------------------------------------------------------------- start
  window.fourdGallery = {
    register: function (id, kind, b64, meta) {
      var v = views[id];
      if (!v) return console.error('fourd gallery: no view for model ' + id);
      v.register(kind, b64, meta || {});
    },
    status: status,
    /** A promise of status() once every view on screen is loaded and drawn (or failed) in two frames since this
     * call, or after timeoutMs. */
    settled: function (timeoutMs) {
      return new Promise(function (resolve) {
        waiters.push({resolve: resolve, deadline: performance.now() + (timeoutMs || 30000), frame: frameCount});
        settle();
      });
    },
    togglePlay: togglePlay,
    /** Forget the longest frame gap so far (status().maxFrameGapMs then covers what follows). */
    resetFrameGap: function () { maxGap = 0; lastFrame = 0; },
  };

  var els = document.querySelectorAll('.fd-card');
  for (var i = 0; i < els.length; i++) cards.push(new Card(els[i]));
  // the cards near the screen now start loading at once, before the renderer (slow to start) and the observer
  cards.forEach(function (card) {
    card.el.__fdCard = card;
    if (distance(card.el) <= config.preloadMargin) {
      card.near = true;
      card.views.forEach(function (v) { v.request(); });
    }
  });
  try {
    renderer = new THREE.WebGLRenderer({antialias: antialias(config.antialias), alpha: true});
  } catch (e) {
    return noWebGL(e.message);
  }
  dpr = Math.min(window.devicePixelRatio || 1, config.maxPixelRatio);   // the renderer's own ratio stays 1
  renderer.setClearColor(0x000000, 0);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  loader = new THREE.GLTFLoader();

  var observer = new IntersectionObserver(function (entries) {
    entries.forEach(function (e) {
      var card = e.target.__fdCard;
      card.near = e.isIntersecting;
      card.lastNear = performance.now();
      if (card.near) card.views.forEach(function (v) { v.request(); });
    });
    evict();
    pump();   // the queue's order follows the scroll
  }, {rootMargin: config.preloadMargin + 'px 0px'});
  cards.forEach(function (card) { observer.observe(card.el); });

  var play = document.getElementById('fd-play');
  if (play) play.addEventListener('click', togglePlay);
  document.addEventListener('keydown', function (e) {
    if (e.code === 'Space' && e.target === document.body) { e.preventDefault(); togglePlay(); }
  });
  requestAnimationFrame(frame);
})();
