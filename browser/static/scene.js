/* DriveVer scene page: show one planner's layer of the bird's-eye view and highlight its rows (from the URL's #planner). */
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
  window.addEventListener("hashchange", show);
  show();
})();
