/*
 * safe-manip episode viewer: draws one replay (safe_manip.viz.replay.Replay) with three.js.
 *
 * Everything in the data is in world coordinates [m] (z up), wrenches in world axes at the
 * gripper point [N, N·m]. window.safeManipViewer(THREE, data) builds the scene once and then
 * only moves it: each frame sets the arm's links, the object's pose, the elements' ends and
 * colours, the wrench arrows, the path so far and the panel.
 */
(function () {
  "use strict";

  var ARM_COLOR = 0xe8833a;
  var REGION_COLORS = ["#1b9e77", "#7570b3", "#e7298a", "#66a61e", "#1f78b4", "#a6761d"];
  var STATUS_COLORS = {
    probing: "#6c757d", normal: "#2e8b57", limit_active: "#b8860b", exploring: "#17a2b8",
    recovering: "#c0392b", hold_bad_measurement: "#7f1d1d", hold_solver_failure: "#7f1d1d",
    assumption_failed: "#000000", goal_reached: "#1e6fd9"
  };
  // Force colour map, low to high: blue, purple, red.
  var FORCE_STOPS = [[0x3b, 0x6f, 0xb6], [0x96, 0x50, 0xaa], [0xd6, 0x27, 0x28]];

  function byId(id) { return document.getElementById(id); }

  function fmt(value, digits, unit) {
    if (value === null || value === undefined || !isFinite(value)) { return "–"; }
    return value.toFixed(digits) + (unit ? " " + unit : "");
  }

  function safeManipViewer(THREE, data) {
    var frames = data.frames;
    var meta = data.meta;
    var nFrames = frames.t.length;
    var view = byId("sm-view");
    var envRadius = data.camera.environment.radius;
    var Y = new THREE.Vector3(0, 1, 0);

    // ------------------------------------------------------------ renderer, scene, camera
    var renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    renderer.setPixelRatio(window.devicePixelRatio || 1);
    view.insertBefore(renderer.domElement, view.firstChild);
    renderer.domElement.tabIndex = 0;
    var scene = new THREE.Scene();
    scene.background = new THREE.Color(0xf4f5f7);
    var camera = new THREE.PerspectiveCamera(40, 1, 0.005, 50);
    camera.up.set(0, 0, 1);
    scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8f98, 1.6));
    var sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(2, -3, 4);
    scene.add(sun);
    var grid = new THREE.GridHelper(2, 20, 0xb9c0c8, 0xd9dee3);
    grid.rotation.x = Math.PI / 2; // the ground is the world x-y plane
    scene.add(grid);

    function color(hex) { return new THREE.Color(hex); }
    function standard(hex, options) {
      var m = new THREE.MeshStandardMaterial({ color: hex, roughness: 0.55, metalness: 0.05 });
      if (options) { Object.assign(m, options); }
      return m;
    }
    var unitCylinder = new THREE.CylinderGeometry(1, 1, 1, 16, 1);
    var unitSphere = new THREE.SphereGeometry(1, 20, 12);
    var unitCone = new THREE.ConeGeometry(1, 1, 16, 1);

    // A cylinder from a to b (radius r): a unit cylinder placed, turned and scaled.
    function rod(material, radius) {
      var mesh = new THREE.Mesh(unitCylinder, material);
      mesh.userData.radius = radius;
      return mesh;
    }
    var _d = new THREE.Vector3();
    function placeRod(mesh, a, b) {
      _d.subVectors(b, a);
      var length = _d.length();
      mesh.visible = length > 1e-6;
      if (!mesh.visible) { return; }
      mesh.position.addVectors(a, b).multiplyScalar(0.5);
      mesh.quaternion.setFromUnitVectors(Y, _d.divideScalar(length));
      mesh.scale.set(mesh.userData.radius, length, mesh.userData.radius);
    }
    function ball(material, radius) {
      var mesh = new THREE.Mesh(unitSphere, material);
      mesh.scale.setScalar(radius);
      return mesh;
    }
    function vec(a) { return new THREE.Vector3(a[0], a[1], a[2]); }
    function quat(q) { return new THREE.Quaternion(q[0], q[1], q[2], q[3]); }

    // A triad of the x, y, z axes (red, green, blue) as rods of the given length.
    function triad(length, radius, opacity) {
      var group = new THREE.Group();
      [[1, 0, 0, 0xd62728], [0, 1, 0, 0x2ca02c], [0, 0, 1, 0x1f77b4]].forEach(function (axis) {
        var material = standard(axis[3]);
        if (opacity < 1) { material.transparent = true; material.opacity = opacity; }
        var r = rod(material, radius);
        placeRod(r, new THREE.Vector3(), new THREE.Vector3(axis[0], axis[1], axis[2]).multiplyScalar(length));
        group.add(r);
      });
      return group;
    }

    // An arrow (shaft + cone) from the origin of its group along dir, of a given length.
    function arrow(hex, radius) {
      var material = standard(hex);
      var group = new THREE.Group();
      var shaft = rod(material, radius);
      var head = new THREE.Mesh(unitCone, material);
      group.add(shaft, head);
      group.userData = { shaft: shaft, head: head, radius: radius };
      return group;
    }
    var _o = new THREE.Vector3();
    var _tip = new THREE.Vector3();
    function setArrow(group, origin, dir, length) {
      var u = group.userData;
      group.visible = isFinite(length) && length > 1e-4;
      if (!group.visible) { return; }
      var headLength = Math.min(0.35 * length, 6 * u.radius);
      _tip.copy(dir).normalize().multiplyScalar(length - headLength).add(origin);
      placeRod(u.shaft, origin, _tip);
      u.head.position.copy(dir).normalize().multiplyScalar(headLength / 2).add(_tip);
      u.head.quaternion.setFromUnitVectors(Y, _o.copy(dir).normalize());
      u.head.scale.set(2.2 * u.radius, headLength, 2.2 * u.radius);
    }

    function forceColor(force, target) {
      var x = meta.force_scale > 0 ? Math.min(Math.max(force / meta.force_scale, 0), 1) : 0;
      var s = x * (FORCE_STOPS.length - 1);
      var i = Math.min(Math.floor(s), FORCE_STOPS.length - 2);
      var f = s - i;
      var a = FORCE_STOPS[i];
      var b = FORCE_STOPS[i + 1];
      target.setRGB((a[0] + f * (b[0] - a[0])) / 255, (a[1] + f * (b[1] - a[1])) / 255,
        (a[2] + f * (b[2] - a[2])) / 255, THREE.SRGBColorSpace);
      return target;
    }

    // ------------------------------------------------------------ the arm
    var arm = data.arm;
    var r = arm.radius;
    var armMaterial = standard(ARM_COLOR);
    var jointMaterial = standard(0x4a4f57);
    // The tool is see-through: the wrench arrows at its tip often point back along it.
    var toolMaterial = standard(0x8d99a6, { transparent: true, opacity: 0.45, depthWrite: false });
    var links = arm.links.map(function (link) {
      var mesh = rod(link[2] === "tool" ? toolMaterial : armMaterial, link[2] === "tool" ? 0.45 * r : r);
      scene.add(mesh);
      return { a: link[0], b: link[1], mesh: mesh };
    });
    var joints = arm.joints.map(function (point) {
      var mesh = rod(jointMaterial, 1.15 * r);
      scene.add(mesh);
      return { point: point, mesh: mesh };
    });
    var elbows = arm.points.map(function () {
      var mesh = ball(armMaterial, r);
      scene.add(mesh);
      return mesh;
    });

    // ------------------------------------------------------------ the grasped object
    var object = new THREE.Group();
    scene.add(object);
    var shape = data.object;
    var small = 0.012 * envRadius + 0.002;
    var objectMaterial = standard(0x5dade2, { transparent: true, opacity: 0.75, side: THREE.DoubleSide });
    if (shape.triangles.length) {
      var hull = new THREE.BufferGeometry();
      hull.setAttribute("position", new THREE.Float32BufferAttribute([].concat.apply([], shape.points), 3));
      hull.setIndex([].concat.apply([], shape.triangles));
      hull.computeVertexNormals();
      object.add(new THREE.Mesh(hull, objectMaterial));
    }
    var frameMaterial = standard(0x34495e);
    shape.points.forEach(function (p, i) {
      if (i === 0) { return; }
      var link = rod(frameMaterial, 0.5 * small);
      placeRod(link, new THREE.Vector3(), vec(p));
      object.add(link);
      var marker = ball(frameMaterial, 1.3 * small);
      marker.position.copy(vec(p));
      object.add(marker);
    });
    object.add(triad(0.35 * envRadius, 0.35 * small, 1));

    // ------------------------------------------------------------ the environment
    var anchorMaterial = standard(0x2d3436);
    var elements = data.elements.map(function (el) {
      var item = { el: el, materials: [] };
      var m;
      if (el.kind === "line_spring") {
        m = standard(0x3b6fb6, { transparent: true });
        item.materials.push(m);
        item.spring = rod(m, 1.1 * small);
        item.anchor = vec(el.anchor);
        item.attachment = vec(el.attachment);
        var block = new THREE.Mesh(new THREE.BoxGeometry(1, 1, 1), anchorMaterial);
        block.scale.setScalar(3 * small);
        block.position.copy(item.anchor);
        scene.add(item.spring, block);
      } else if (el.kind === "membrane") {
        var n = el.ring.length;
        m = standard(0x3b6fb6, { transparent: true, opacity: 0.45, side: THREE.DoubleSide, depthWrite: false });
        item.materials.push(m);
        var positions = [0, 0, 0];
        el.ring.forEach(function (p) { positions.push(p[0], p[1], p[2]); });
        var surface = new THREE.BufferGeometry();
        surface.setAttribute("position", new THREE.Float32BufferAttribute(positions, 3));
        var index = [];
        for (var i = 1; i <= n; i++) { index.push(0, i, i % n + 1); }
        surface.setIndex(index);
        item.surface = surface;
        var springLines = new THREE.BufferGeometry();
        springLines.setAttribute("position", new THREE.Float32BufferAttribute(new Array(6 * n).fill(0), 3));
        var lineMaterial = new THREE.LineBasicMaterial({ color: 0x2d3436, transparent: true });
        item.materials.push(lineMaterial);
        item.lines = springLines;
        var ring = new THREE.BufferGeometry().setFromPoints(el.ring.map(vec));
        scene.add(new THREE.Mesh(surface, m), new THREE.LineSegments(springLines, lineMaterial),
          new THREE.LineLoop(ring, lineMaterial));
        item.ring = el.ring.map(vec);
        item.attachment = vec(el.attachment);
      } else if (el.kind === "bushing") {
        var anchorFrame = triad(0.3 * envRadius, 0.35 * small, 1);
        anchorFrame.position.copy(vec(el.anchor.position));
        anchorFrame.quaternion.copy(quat(el.anchor.quaternion));
        m = standard(0x3b6fb6, { transparent: true, opacity: 0.5 });
        item.materials.push(m);
        item.body = ball(m, 5 * small);
        item.body.position.copy(anchorFrame.position);
        item.link = rod(standard(0x3b6fb6), 1.1 * small);
        item.materials.push(item.link.material);
        var attached = triad(0.2 * envRadius, 0.3 * small, 0.8);
        attached.position.copy(vec(el.attachment.position));
        attached.quaternion.copy(quat(el.attachment.quaternion));
        object.add(attached);
        item.anchor = anchorFrame.position.clone();
        item.attachment = vec(el.attachment.position);
        scene.add(anchorFrame, item.body, item.link);
      }
      item.baseOpacity = item.materials.map(function (mat) { return mat.opacity; });
      return item;
    });

    // ------------------------------------------------------------ wrench, limit, goal, path
    var arrowRadius = 0.6 * small;
    var forceTrue = arrow(0xc0392b, arrowRadius);
    // The measured force as a translucent sleeve around the true one: both stay visible.
    var forceMeasured = arrow(0x2471a3, 1.7 * arrowRadius);
    forceMeasured.userData.shaft.material.transparent = true;
    forceMeasured.userData.shaft.material.opacity = 0.4;
    forceMeasured.userData.shaft.material.depthWrite = false;
    var momentTrue = arrow(0x8e44ad, 0.7 * arrowRadius);
    scene.add(forceTrue, forceMeasured, momentTrue);
    var limitRadius = meta.w_max * meta.wrench_scale;
    var limit = new THREE.Group();
    limit.add(new THREE.Mesh(unitSphere, new THREE.MeshBasicMaterial({
      color: 0x8d99a6, transparent: true, opacity: 0.08, depthWrite: false })));
    var circle = [];
    for (var k = 0; k <= 96; k++) {
      circle.push(new THREE.Vector3(Math.cos(k * Math.PI / 48), Math.sin(k * Math.PI / 48), 0));
    }
    var circleGeometry = new THREE.BufferGeometry().setFromPoints(circle);
    var circleMaterial = new THREE.LineBasicMaterial({ color: 0x616e7c, transparent: true, opacity: 0.55 });
    [[0, 0, 0], [Math.PI / 2, 0, 0], [0, Math.PI / 2, 0]].forEach(function (e) {
      var c = new THREE.Line(circleGeometry, circleMaterial);
      c.rotation.set(e[0], e[1], e[2]);
      limit.add(c);
    });
    limit.scale.setScalar(limitRadius);
    scene.add(limit);

    var goal = triad(0.45 * envRadius, 0.5 * small, 0.9);
    goal.position.copy(vec(data.goal.position));
    goal.quaternion.copy(quat(data.goal.quaternion));
    scene.add(goal);
    var task = triad(0.2 * envRadius, 0.25 * small, 0.45);
    task.position.copy(vec(data.task_frame.position));
    task.quaternion.copy(quat(data.task_frame.quaternion));
    scene.add(task);

    var pathPoints = frames.object.map(function (o) { return new THREE.Vector3(o[0], o[1], o[2]); });
    scene.add(new THREE.Line(new THREE.BufferGeometry().setFromPoints(pathPoints),
      new THREE.LineBasicMaterial({ color: 0xaab4be })));
    var dots = new THREE.InstancedMesh(unitSphere, new THREE.MeshBasicMaterial({ color: 0xffffff }), nFrames);
    var dotMatrix = new THREE.Matrix4();
    var dotColor = new THREE.Color();
    pathPoints.forEach(function (p, i) {
      dotMatrix.makeScale(0.8 * small, 0.8 * small, 0.8 * small).setPosition(p);
      dots.setMatrixAt(i, dotMatrix);
      var region = frames.region[i];
      dots.setColorAt(i, dotColor.set(region >= 0 ? REGION_COLORS[region % REGION_COLORS.length] : "#616e7c"));
    });
    scene.add(dots);

    // ------------------------------------------------------------ labels (HTML over the view)
    var labelBox = byId("sm-labels");
    var labels = [];
    function addLabel(text, position, fromFrame, border) {
      var div = document.createElement("div");
      div.className = "sm-label";
      div.textContent = text;
      if (border) { div.style.borderColor = border; div.style.color = border; }
      labelBox.appendChild(div);
      labels.push({ div: div, position: position, fromFrame: fromFrame });
    }
    addLabel("goal", goal.position.clone(), 0, null);
    data.regions.forEach(function (region) {
      if (region.frame === null) { return; }
      var c = REGION_COLORS[region.index % REGION_COLORS.length];
      addLabel("R" + (region.index + 1) + " " + region.label, pathPoints[region.frame].clone(), region.frame, c);
    });

    // ------------------------------------------------------------ the panel (static parts)
    byId("sm-name").textContent = meta.name;
    byId("sm-run").textContent = meta.robot + " · " + meta.planner + "/" + meta.solver + " · " +
      meta.ticks + " ticks (" + nFrames + " shown) · " +
      (meta.reached_goal ? "reached the goal" : "stopped short of the goal") +
      " · max ratio " + meta.max_wrench_ratio.toFixed(3);
    byId("sm-description").textContent = meta.description;
    byId("sm-force-scale").textContent = "spring force 0 … " + meta.force_scale.toFixed(1) + " N";
    byId("sm-limit-key").textContent = "the limit w_max = " + meta.w_max + " N";
    byId("sm-scale-key").textContent = "arrows " + (1000 * meta.wrench_scale).toFixed(1) +
      " mm per N; moments divided by L = " + meta.limit_length + " m, as in the limit";
    var regionList = byId("sm-regions");
    if (data.regions.length) {
      var title = document.createElement("h2");
      title.textContent = "stiffness regions (" + (meta.region_source === "controller" ?
        "the controller's atlas" : "re-derived from the recorded K̂") + ")";
      regionList.appendChild(title);
      data.regions.forEach(function (region) {
        var row = document.createElement("div");
        var swatch = document.createElement("span");
        swatch.className = "sm-swatch";
        swatch.style.background = REGION_COLORS[region.index % REGION_COLORS.length];
        row.appendChild(swatch);
        row.appendChild(document.createTextNode("R" + (region.index + 1) + ": " + region.label +
          (region.frame === null ? "" : " (from t = " + frames.t[region.frame].toFixed(2) + " s)")));
        regionList.appendChild(row);
      });
    }

    // ------------------------------------------------------------ the chart
    var chart = byId("sm-chart");
    var ctx = chart.getContext("2d");
    var tEnd = Math.max(frames.t[nFrames - 1], 1e-9);
    var yTop = Math.max(1.2, 1.05 * Math.max.apply(null, frames.wrench_ratio));
    var strip = 16;
    function xOf(t) { return 8 + (chart.width - 16) * t / tEnd; }
    function yOf(v) { return 8 + (chart.height - strip - 16) * (1 - v / yTop); }
    function drawSeries(values, style) {
      ctx.strokeStyle = style;
      ctx.lineWidth = 2;
      ctx.beginPath();
      var pen = false;
      values.forEach(function (v, i) {
        if (v === null) { pen = false; return; }
        if (pen) { ctx.lineTo(xOf(frames.t[i]), yOf(v)); } else { ctx.moveTo(xOf(frames.t[i]), yOf(v)); }
        pen = true;
      });
      ctx.stroke();
    }
    function drawChart(frame) {
      ctx.clearRect(0, 0, chart.width, chart.height);
      ctx.fillStyle = "#ffffff";
      ctx.fillRect(0, 0, chart.width, chart.height);
      for (var i = 0; i < nFrames; i++) {
        var x0 = xOf(frames.t[i]);
        var x1 = i + 1 < nFrames ? xOf(frames.t[i + 1]) : x0 + 1;
        ctx.fillStyle = STATUS_COLORS[meta.statuses[frames.status[i]]] || "#999";
        ctx.fillRect(x0, chart.height - strip, Math.max(x1 - x0, 1), strip - 2);
      }
      ctx.strokeStyle = "#c0392b";
      ctx.setLineDash([6, 4]);
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      ctx.moveTo(8, yOf(1));
      ctx.lineTo(chart.width - 8, yOf(1));
      ctx.stroke();
      ctx.setLineDash([]);
      drawSeries(frames.measured_ratio, "#9fb3c8");
      drawSeries(frames.wrench_ratio, "#243b53");
      ctx.fillStyle = "#616e7c";
      ctx.font = "20px sans-serif";
      ctx.fillText("limit", chart.width - 58, yOf(1) - 6);
      var x = xOf(frames.t[frame]);
      ctx.strokeStyle = "#1f2933";
      ctx.lineWidth = 2;
      ctx.beginPath();
      ctx.moveTo(x, 4);
      ctx.lineTo(x, chart.height - 2);
      ctx.stroke();
    }

    // ------------------------------------------------------------ camera and its controls
    var orbit = { target: new THREE.Vector3(), radius: 1, theta: data.camera.azimuth, phi: 0.8 };
    function applyCamera() {
      var s = Math.sin(orbit.phi);
      camera.position.set(orbit.target.x + orbit.radius * s * Math.cos(orbit.theta),
        orbit.target.y + orbit.radius * s * Math.sin(orbit.theta),
        orbit.target.z + orbit.radius * Math.cos(orbit.phi));
      camera.lookAt(orbit.target);
      requestRender();
    }
    function frameSphere(sphere) {
      orbit.target.copy(vec(sphere.center));
      orbit.radius = 1.2 * sphere.radius / Math.sin(THREE.MathUtils.degToRad(camera.fov / 2));
      orbit.theta = data.camera.azimuth;
      orbit.phi = 0.8;
      applyCamera();
    }
    var drag = null;
    var canvas = renderer.domElement;
    canvas.addEventListener("contextmenu", function (e) { e.preventDefault(); });
    canvas.addEventListener("pointerdown", function (e) {
      drag = { x: e.clientX, y: e.clientY, pan: e.button !== 0 || e.shiftKey };
      canvas.setPointerCapture(e.pointerId);
    });
    canvas.addEventListener("pointerup", function () { drag = null; });
    canvas.addEventListener("pointermove", function (e) {
      if (!drag) { return; }
      var dx = e.clientX - drag.x;
      var dy = e.clientY - drag.y;
      drag.x = e.clientX;
      drag.y = e.clientY;
      if (drag.pan) {
        var scale = 2 * orbit.radius * Math.tan(THREE.MathUtils.degToRad(camera.fov / 2)) / canvas.clientHeight;
        var right = new THREE.Vector3().setFromMatrixColumn(camera.matrix, 0);
        var up = new THREE.Vector3().setFromMatrixColumn(camera.matrix, 1);
        orbit.target.addScaledVector(right, -dx * scale).addScaledVector(up, dy * scale);
      } else {
        orbit.theta -= 0.006 * dx;
        orbit.phi = Math.min(Math.max(orbit.phi - 0.006 * dy, 0.02), Math.PI - 0.02);
      }
      applyCamera();
    });
    canvas.addEventListener("wheel", function (e) {
      e.preventDefault();
      orbit.radius *= Math.exp(0.0012 * e.deltaY);
      applyCamera();
    }, { passive: false });

    // ------------------------------------------------------------ one frame
    var current = 0;
    var point = new THREE.Vector3();
    var pointB = new THREE.Vector3();
    var gripper = new THREE.Vector3();
    var tmp = new THREE.Vector3();
    var tmpColor = new THREE.Color();
    function showFrame(f) {
      current = f;
      var points = frames.points[f];
      links.forEach(function (link) {
        placeRod(link.mesh, point.fromArray(points[link.a]), pointB.fromArray(points[link.b]));
      });
      elbows.forEach(function (mesh, i) {
        mesh.position.fromArray(points[i]);
        mesh.visible = i > 0 && i < points.length - 1;
      });
      joints.forEach(function (joint, i) {
        var axis = frames.axes[f][i];
        var c = point.fromArray(points[joint.point]);
        tmp.fromArray(axis).multiplyScalar(1.2 * r);
        placeRod(joint.mesh, pointB.copy(c).sub(tmp), tmp.add(c));
      });
      var o = frames.object[f];
      object.position.set(o[0], o[1], o[2]);
      object.quaternion.set(o[3], o[4], o[5], o[6]);
      object.updateMatrixWorld(true);
      gripper.copy(object.position);

      elements.forEach(function (item, i) {
        var force = frames.element_force[f][i];
        var on = frames.active[f][i] === 1;
        item.materials.forEach(function (mat, j) {
          if (on) { forceColor(force, mat.color); } else { mat.color.set(0xb0b7bf); }
          mat.opacity = on ? (item.baseOpacity[j] === undefined ? 1 : item.baseOpacity[j]) : 0.2;
        });
        if (item.el.kind === "line_spring") {
          placeRod(item.spring, item.anchor, object.localToWorld(point.copy(item.attachment)));
        } else if (item.el.kind === "membrane") {
          var contact = object.localToWorld(point.copy(item.attachment));
          var pos = item.surface.getAttribute("position");
          pos.setXYZ(0, contact.x, contact.y, contact.z);
          pos.needsUpdate = true;
          item.surface.computeVertexNormals();
          item.surface.computeBoundingSphere();
          var lines = item.lines.getAttribute("position");
          item.ring.forEach(function (anchor, j) {
            lines.setXYZ(2 * j, anchor.x, anchor.y, anchor.z);
            lines.setXYZ(2 * j + 1, contact.x, contact.y, contact.z);
          });
          lines.needsUpdate = true;
          item.lines.computeBoundingSphere();
        } else if (item.el.kind === "bushing") {
          placeRod(item.link, item.anchor, object.localToWorld(point.copy(item.attachment)));
        }
      });

      var wt = frames.wrench_true[f];
      var wm = frames.wrench[f];
      var L = meta.limit_length;
      tmp.set(wt[0], wt[1], wt[2]);
      setArrow(forceTrue, gripper, tmp, tmp.length() * meta.wrench_scale);
      tmp.set(wt[3] / L, wt[4] / L, wt[5] / L);
      setArrow(momentTrue, gripper, tmp, tmp.length() * meta.wrench_scale);
      if (wm[0] === null) {
        forceMeasured.visible = false; // sensor dropout
      } else {
        tmp.set(wm[0], wm[1], wm[2]);
        setArrow(forceMeasured, gripper, tmp, tmp.length() * meta.wrench_scale);
      }
      limit.position.copy(gripper);
      dots.count = f + 1;

      // Panel.
      var status = meta.statuses[frames.status[f]];
      var badge = byId("sm-status");
      badge.textContent = status.replace(/_/g, " ");
      badge.style.background = STATUS_COLORS[status] || "#999";
      byId("sm-time").textContent = frames.t[f].toFixed(3) + " s (tick " + frames.tick[f] + ")";
      var ratio = frames.wrench_ratio[f];
      byId("sm-ratio").textContent = fmt(ratio, 3);
      var bar = byId("sm-ratio-bar");
      bar.style.width = Math.min(100, 100 * ratio) + "%";
      bar.style.background = ratio >= 1 ? "#c0392b" : (ratio > 0.9 ? "#b8860b" : "#2e8b57");
      byId("sm-measured").textContent = fmt(frames.measured_ratio[f], 3);
      byId("sm-force").textContent = fmt(frames.force[f], 2, "N");
      byId("sm-kerr").textContent = fmt(100 * frames.stiffness_error[f], 1, "%");
      byId("sm-poserr").textContent = fmt(1000 * frames.position_error[f], 2, "mm") + ", " +
        fmt(1000 * frames.orientation_error[f], 1, "mrad");
      var region = frames.region[f];
      var regionBox = byId("sm-region");
      regionBox.textContent = region >= 0 ? "R" + (region + 1) + " " + data.regions[region].label : "none yet";
      regionBox.style.color = region >= 0 ? REGION_COLORS[region % REGION_COLORS.length] : "";
      byId("sm-slider").value = String(f);
      byId("sm-clock").textContent = "t = " + frames.t[f].toFixed(3) + " / " + meta.duration.toFixed(3) + " s";
      drawChart(f);
      document.body.setAttribute("data-frame", String(f));
      requestRender();
    }

    // ------------------------------------------------------------ rendering and playback
    var pending = false;
    function layout() {
      var w = Math.max(view.clientWidth, 1);
      var h = Math.max(view.clientHeight, 1);
      renderer.setSize(w, h, false);
      camera.aspect = w / h;
      camera.updateProjectionMatrix();
    }
    function render() {
      pending = false;
      renderer.render(scene, camera);
      var w = view.clientWidth;
      var h = view.clientHeight;
      var placed = []; // screen boxes of the labels shown so far: later ones move down past them
      labels.forEach(function (label) {
        tmp.copy(label.position).project(camera);
        var visible = current >= label.fromFrame && tmp.z < 1 && Math.abs(tmp.x) < 1.05 && Math.abs(tmp.y) < 1.05;
        label.div.style.display = visible ? "block" : "none";
        if (!visible) { return; }
        var x = (tmp.x + 1) / 2 * w;
        var y = (1 - tmp.y) / 2 * h;
        var bw = label.div.offsetWidth;
        var bh = label.div.offsetHeight + 2;
        // Each move puts it 1 px clear below the one it overlaps, so y only grows: a pass
        // per placed label suffices.
        for (var pass = 0; pass <= placed.length; pass++) {
          var moved = false;
          for (var i = 0; i < placed.length; i++) {
            var p = placed[i];
            if (Math.abs(p.x - x) < (p.w + bw) / 2 && Math.abs(p.y - y) < (p.h + bh) / 2) {
              y = p.y + (p.h + bh) / 2 + 1;
              moved = true;
            }
          }
          if (!moved) { break; }
        }
        placed.push({ x: x, y: y, w: bw, h: bh });
        label.div.style.left = x + "px";
        label.div.style.top = y + "px";
      });
    }
    function requestRender() {
      if (!pending) { pending = true; requestAnimationFrame(render); }
    }
    window.addEventListener("resize", function () { layout(); requestRender(); });

    var playing = false;
    var clock = 0;
    var last = null;
    var playButton = byId("sm-play");
    function frameAt(t) { // the last frame at or before time t
      var lo = 0;
      var hi = nFrames - 1;
      while (lo < hi) {
        var mid = (lo + hi + 1) >> 1;
        if (frames.t[mid] <= t) { lo = mid; } else { hi = mid - 1; }
      }
      return lo;
    }
    function setPlaying(on) {
      playing = on;
      playButton.innerHTML = on ? "&#10074;&#10074;" : "&#9654;";
      if (on) {
        if (current >= nFrames - 1) { current = 0; }
        clock = frames.t[current];
        last = null;
        requestAnimationFrame(tick);
      }
    }
    function tick(now) {
      if (!playing) { return; }
      if (last !== null) { clock += (now - last) / 1000 * Number(byId("sm-speed").value); }
      last = now;
      var f = frameAt(clock);
      if (f !== current) { showFrame(f); }
      if (f >= nFrames - 1) { setPlaying(false); return; }
      requestAnimationFrame(tick);
    }
    playButton.addEventListener("click", function () { setPlaying(!playing); });
    byId("sm-slider").max = String(nFrames - 1);
    byId("sm-slider").addEventListener("input", function (e) {
      setPlaying(false);
      showFrame(Number(e.target.value));
    });
    chart.addEventListener("click", function (e) {
      var rect = chart.getBoundingClientRect();
      var x = (e.clientX - rect.left) / rect.width * chart.width;
      setPlaying(false);
      showFrame(frameAt((x - 8) / (chart.width - 16) * tEnd));
    });
    document.addEventListener("keydown", function (e) {
      if (e.target && (e.target.tagName === "INPUT" || e.target.tagName === "SELECT")) { return; }
      if (e.key === " ") { e.preventDefault(); setPlaying(!playing); }
      if (e.key === "ArrowRight") { setPlaying(false); showFrame(Math.min(current + 1, nFrames - 1)); }
      if (e.key === "ArrowLeft") { setPlaying(false); showFrame(Math.max(current - 1, 0)); }
    });
    byId("sm-cam-env").addEventListener("click", function () { frameSphere(data.camera.environment); });
    byId("sm-cam-all").addEventListener("click", function () { frameSphere(data.camera.all); });

    // Start: #t=SECONDS or #frame=N selects a time (paused), #view=all|environment the camera,
    // #az=DEG&el=DEG its azimuth about z and elevation, #zoom=F; #play plays from there;
    // without a time, the replay plays from the start.
    var params = new URLSearchParams(window.location.hash.replace(/^#/, ""));
    layout();
    frameSphere(params.get("view") === "all" ? data.camera.all : data.camera.environment);
    if (params.has("az")) { orbit.theta = THREE.MathUtils.degToRad(parseFloat(params.get("az")) || 0); }
    if (params.has("el")) { orbit.phi = THREE.MathUtils.degToRad(90 - (parseFloat(params.get("el")) || 0)); }
    if (params.has("zoom")) { orbit.radius /= Math.max(parseFloat(params.get("zoom")) || 1, 1e-3); }
    applyCamera();
    var start = 0;
    if (params.has("frame")) { start = Math.min(Math.max(parseInt(params.get("frame"), 10) || 0, 0), nFrames - 1); }
    if (params.has("t")) { start = frameAt(parseFloat(params.get("t")) || 0); }
    showFrame(start);
    render();
    document.body.setAttribute("data-ready", "1");
    if (params.has("play") || !(params.has("t") || params.has("frame"))) { setPlaying(true); }
  }

  window.safeManipViewer = safeManipViewer;
})();
