// The rating page: time from the picture shown to the answer, one answer per page, keys 1 to 5.
// In a study with the first-block question (the form's data-first-block lists the ratings it
// follows), such a rating is held back while the participant clicks the block they think falls
// first, or skips; the click's pixel is sent in the picture's own pixels, scaled from its size on
// the screen.
(function () {
  var form = document.getElementById("rate"), img = document.getElementById("stimulus");
  var ask = (form.dataset.firstBlock || "").split(" ").filter(Boolean);
  var t0 = performance.now(), t1 = 0, sent = false, asking = false;
  if (!img.complete) img.addEventListener("load", function () { t0 = performance.now(); });

  function field(name, value) {
    var input = document.createElement("input");
    input.type = "hidden";
    input.name = name;
    input.value = value;
    form.appendChild(input);
  }

  function send() {
    sent = true;
    form.submit();
  }

  function askFirstBlock(rating) {
    asking = true;
    t1 = performance.now();
    field("rating", rating);
    document.getElementById("ratings").hidden = true;
    document.getElementById("first-block").hidden = false;
    document.getElementById("hint").textContent = "Or press Escape to skip.";
    img.classList.add("pick");
    document.getElementById("skip").addEventListener("click", function () { if (!sent) send(); });
    img.addEventListener("click", function (e) {
      if (sent) return;
      var box = img.getBoundingClientRect(), w = img.naturalWidth, h = img.naturalHeight;
      var x = Math.floor((e.clientX - box.left) * w / box.width);
      var y = Math.floor((e.clientY - box.top) * h / box.height);
      field("click_x", Math.min(w - 1, Math.max(0, x)));
      field("click_y", Math.min(h - 1, Math.max(0, y)));
      field("click_ms", Math.max(0, Math.round(performance.now() - t1)));
      send();
    });
  }

  form.addEventListener("submit", function (e) {
    if (sent || asking) { e.preventDefault(); return; }
    form.elements["response_ms"].value = Math.max(0, Math.round(performance.now() - t0));
    var rating = e.submitter ? e.submitter.value : "";
    if (ask.indexOf(rating) >= 0) {
      e.preventDefault();
      askFirstBlock(rating);
      return;
    }
    sent = true;
  });
  document.addEventListener("keydown", function (e) {
    if (e.repeat || e.altKey || e.ctrlKey || e.metaKey || sent) return;
    if (asking) {
      if (e.key === "Escape") { e.preventDefault(); send(); }
      return;
    }
    var b = form.querySelector('button[value="' + e.key + '"]');
    if (b) { e.preventDefault(); b.click(); }
  });
  document.body.dataset.ready = "1";
})();
