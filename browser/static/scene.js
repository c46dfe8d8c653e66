/* DriveVer scene page: show one planner's layer of the bird's-eye view and of the camera overlays and highlight its
   rows (from the URL's #planner); the check boxes show or hide each trajectory on the cameras. */
(function () {
  "use strict";
  function show() {
    var want = decodeURIComponent(location.hash.slice(1)) || document.body.getAttribute("data-default");
    var known = document.querySelector('.tab[data-planner="' + want + '"]');
    if (!known) want = document.body.getAttribute("data-default");
    document.querySelectorAll(".layer").forEach(function (g) {
      g.style.display = g.getAttribute("data-planner") === want ? "" : "none";
    });
    document.querySelectorAll(".tab, #subscores tbody tr").forEach(function (el) {
      el.classList.toggle("active", el.getAttribute("data-planner") === want);
    });
  }
  function overlay(box) {
    var traj = box.getAttribute("data-traj");
    document.querySelectorAll('svg.overlay .traj[data-traj="' + traj + '"]').forEach(function (g) {
      g.style.display = box.checked ? "" : "none";
    });
  }
  document.querySelectorAll("input.overlay-toggle").forEach(function (box) {
    box.addEventListener("change", function () { overlay(box); });
    overlay(box);  // a reloaded page keeps the box's state
  });
  window.addEventListener("hashchange", show);
  show();
})();
